"""Which numeric precision the network runs in on this machine: ``exact`` (float32) or ``fast`` (bf16 stages).

Fast mode (``SIU3R.forward(..., fast=True)``: the cross-view decoder and the DPT heads under bf16 autocast) pays
only where the hardware multiplies bf16 natively: x86 CPUs with AVX512-BF16 or AMX (oneDNN's bf16 kernels) and
CUDA GPUs from compute capability 8.0 (Ampere). Elsewhere bf16 is emulated and fast mode is *slower* than exact
mode (measured 3.9x slower on an AVX2-only AMD EPYC, docs/PERFORMANCE.md "Precision per machine").

``precision="auto"`` therefore asks the hardware (:func:`cpu_info`: ``/proc/cpuinfo`` flags, with torch's own CPU
query where that file does not exist; :func:`cuda_native_bf16`: the device capability) and picks fast mode only
where bf16 is native. The CPU model and flags are also what ``benchmarks/`` print beside every figure.
"""

from __future__ import annotations

import functools
import os
import platform
import warnings
from dataclasses import dataclass

from .options import Literal, get_args, or_list

Precision = Literal["auto", "exact", "fast"]
PRECISIONS = get_args(Precision)

#: oneDNN ISA caps (``ONEDNN_MAX_CPU_ISA``) that still include native bf16 kernels; any other cap disables them
_BF16_ISAS = (
    "ALL",
    "DEFAULT",
    "AVX512_CORE_BF16",
    "AVX512_CORE_FP16",
    "AVX512_CORE_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512",
    "AVX10_1_512_AMX",
    "AVX10_1_512_AMX_FP16",
)
#: measured on an AVX2-only CPU (AMD EPYC, 2 threads, golden 2-view input): fast / exact forward time
EMULATED_FAST_SLOWDOWN = 3.9
#: model configs that ``auto`` may run in fast mode on native bf16 (docs/MODEL.md "Precision per machine"):
#: ``large``, whose network labels are bit-identical in fast mode on the golden inputs and whose forward is most
#: of a run (0.66x of exact's time on an AMX Xeon); not ``tiny``, whose forward is ~0.3 s of a ~3.4 s run and
#: whose lifted labels moved for 9-18 % of the Gaussians on examples/room1-3 (bf16 geometry -> another PnP pose)
AUTO_FAST_MODELS = ("large",)


@dataclass(frozen=True)
class CpuInfo:
    """The CPU model and the instruction-set flags that decide bf16 speed.

    Attributes:
        model: the model name ("AMD EPYC 7B13", "Intel(R) Xeon(R) Platinum 8481C", ...).
        flags: lower-case feature flags as the kernel reports them (``avx2``, ``avx512f``, ``avx512_bf16``,
            ``amx_bf16``, ``amx_tile``, ...).
        onednn_isa: ``ONEDNN_MAX_CPU_ISA`` if set (a cap below AVX512_CORE_BF16 makes bf16 emulated again).
    """

    model: str
    flags: frozenset[str]
    onednn_isa: str | None = None

    @property
    def avx2(self) -> bool:
        return "avx2" in self.flags

    @property
    def avx512f(self) -> bool:
        return "avx512f" in self.flags

    @property
    def avx512_bf16(self) -> bool:
        return "avx512_bf16" in self.flags

    @property
    def amx(self) -> bool:
        return "amx_bf16" in self.flags and "amx_tile" in self.flags

    @property
    def native_bf16(self) -> bool:
        """bf16 matrix work runs on bf16 units (AVX512-BF16 dot products or AMX tiles), not emulated."""
        if not (self.avx512_bf16 or self.amx):
            return False
        return self.onednn_isa is None or self.onednn_isa.upper() in _BF16_ISAS

    def summary(self) -> str:
        """One line for notices and benchmark output: model and the four flags that matter."""
        marks = ", ".join(
            f"{name} {'yes' if on else 'no'}"
            for name, on in (
                ("avx2", self.avx2),
                ("avx512f", self.avx512f),
                ("avx512_bf16", self.avx512_bf16),
                ("amx", self.amx),
            )
        )
        cap = f", ONEDNN_MAX_CPU_ISA={self.onednn_isa}" if self.onednn_isa else ""
        return f"{self.model} ({marks}{cap})"

    def to_json(self) -> dict:
        return {
            "model": self.model,
            "avx2": self.avx2,
            "avx512f": self.avx512f,
            "avx512_bf16": self.avx512_bf16,
            "amx": self.amx,
            "native_bf16": self.native_bf16,
            "onednn_max_cpu_isa": self.onednn_isa,
        }


def _read_proc_cpuinfo(path: str = "/proc/cpuinfo") -> tuple[str, frozenset[str]] | None:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError:
        return None
    model, flags = "", frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = frozenset(value.lower().split())
    return model, flags


def _torch_flags() -> frozenset[str]:
    """The same flags from torch's own CPU query (cpuinfo library), where ``/proc/cpuinfo`` is not available."""
    import torch

    flags = set()
    cap = torch.backends.cpu.get_cpu_capability().lower()  # "avx2", "avx512", "default", ...
    if cap in ("avx2", "avx512"):
        flags.add("avx2")
    if cap == "avx512":
        flags.add("avx512f")
    probes = {"avx512_bf16": "_is_avx512_bf16_supported", "amx_tile": "_is_amx_tile_supported"}
    for flag, name in probes.items():
        fn = getattr(torch.cpu, name, None)
        if fn is not None and fn():
            flags.add(flag)
    if "amx_tile" in flags:  # torch asks for AMX tiles; every AMX CPU so far has the bf16 tiles too
        flags.add("amx_bf16")
    return frozenset(flags)


@functools.lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    """This machine's CPU (read once per process)."""
    found = _read_proc_cpuinfo()
    if found is not None and found[1]:
        model, flags = found
    else:
        model, flags = (found[0] if found else ""), _torch_flags()
    return CpuInfo(
        model or platform.processor() or platform.machine() or "unknown CPU",
        flags,
        os.environ.get("ONEDNN_MAX_CPU_ISA") or None,
    )


def cuda_native_bf16(device) -> tuple[bool, str]:
    """(native bf16?, the GPU as words) for a CUDA device: tensor-core bf16 from compute capability 8.0."""
    import torch

    major, minor = torch.cuda.get_device_capability(device)
    name = torch.cuda.get_device_name(device)
    return (major, minor) >= (8, 0), f"{name} (sm_{major}{minor})"


@dataclass(frozen=True)
class PrecisionChoice:
    """What ``precision=`` resolved to on this machine, and why (recorded in a bundle's provenance).

    Attributes:
        requested: "auto", "exact" or "fast" as given.
        fast: True = the network's fast mode (bf16 decoder and DPT heads), False = float32 throughout.
        reason: one sentence naming the hardware fact that decided it.
        warning: set when an explicit ``fast`` will be slower than exact on this hardware.
    """

    requested: str
    fast: bool
    reason: str
    warning: str | None = None

    @property
    def used(self) -> str:
        return "fast" if self.fast else "exact"

    def notice(self) -> str:
        """The line the CLI prints: what runs, and why."""
        what = "fast (bf16 decoder + DPT heads)" if self.fast else "exact (float32)"
        return f"precision: {what}, {self.reason}"

    def to_json(self) -> dict:
        return {"requested": self.requested, "used": self.used, "reason": self.reason}


def check_precision(requested: str) -> None:
    """Raise ``ParameterError`` naming ``precision`` unless ``requested`` is one of :data:`PRECISIONS`."""
    from .errors import ParameterError

    if requested not in PRECISIONS:
        raise ParameterError("precision", f"{{precision}} must be {or_list(PRECISIONS)} (got {requested!r})")


def resolve_precision(requested: str, device, model: str | None = None) -> PrecisionChoice:
    """Turn ``"auto" | "exact" | "fast"`` into a :class:`PrecisionChoice` for ``device`` (a ``torch.device``).

    ``auto``: fast only where bf16 is native (CPU: AVX512-BF16 or AMX; CUDA: capability >= 8.0) *and* ``model``
    (the config name) is one of :data:`AUTO_FAST_MODELS`; exact elsewhere (any other device type included).
    ``exact`` always runs float32. ``fast`` is honoured everywhere (the network's labels equal exact mode's), with
    a ``warning`` where bf16 is emulated and fast mode is slower.

    Raises:
        ParameterError: ``requested`` is not one of :data:`PRECISIONS`.
    """
    check_precision(requested)
    dev_type = getattr(device, "type", str(device).split(":")[0])
    if dev_type == "cuda":
        native, what = cuda_native_bf16(device)
        fact = f"{what} {'has' if native else 'has no'} native bf16 (from sm_80)"
        slow = "bf16 is emulated there and fast mode is slower than exact"
    elif dev_type == "cpu":
        cpu = cpu_info()
        native = cpu.native_bf16
        if native:
            fact = f"this CPU has native bf16: {cpu.summary()}"
        else:
            fact = f"this CPU has no native bf16 (no avx512_bf16 / amx): {cpu.summary()}"
        slow = (
            f"bf16 is emulated there: fast mode measured {EMULATED_FAST_SLOWDOWN}x slower than exact on an "
            "AVX2-only CPU (docs/PERFORMANCE.md)"
        )
    else:
        native, fact = False, f"no bf16 speed data for device type {dev_type!r}"
        slow = "fast mode is unmeasured on this device"
    if requested == "exact":
        return PrecisionChoice(requested, False, "as requested")
    if requested == "fast":
        if native:
            return PrecisionChoice(requested, True, f"as requested; {fact}")
        return PrecisionChoice(
            requested,
            True,
            f"as requested; {fact}",
            warning=f"precision fast: {fact}; {slow}. Use precision auto or exact",
        )
    if native and model not in AUTO_FAST_MODELS:
        return PrecisionChoice(
            requested,
            False,
            f"auto: {fact}, but fast mode is verified (and worth it) only for "
            f"the {', '.join(AUTO_FAST_MODELS)} model, not {model!r}",
        )
    return PrecisionChoice(requested, native, f"auto: {fact}")


class PrecisionWarning(RuntimeWarning):
    """An explicit ``precision="fast"`` on hardware where bf16 is emulated (slower than exact mode)."""


_WARNED: set[str] = set()


def warn_once(message: str) -> None:
    """One :class:`PrecisionWarning` per message and process (a batch or a notebook loop builds many predictors)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, PrecisionWarning, stacklevel=3)
