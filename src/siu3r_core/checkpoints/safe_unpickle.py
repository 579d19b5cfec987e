"""Reading pickled PyTorch checkpoints without ever executing pickled code.

``torch.load(weights_only=True)`` refuses the authors' Lightning checkpoint because it pickles their
``src.config`` dataclasses. Plain ``torch.load`` would import and run whatever the pickle names. Here the
unpickler resolves only a short allowlist of tensor-rebuilding functions and plain containers; every other
global (a config class, ``os.system``, ``builtins.exec``, ...) becomes an inert :class:`Placeholder` type
that records its arguments and does nothing. The tensors themselves are rebuilt by torch's own zip reader
(optionally memory-mapped), so only ``state_dict`` contents have to be trusted as data.

``torch.load`` hands any zip that looks like a TorchScript archive to ``torch.jit.load``, which runs the archive's
code (a scripted ``__setstate__`` can write files). :func:`refuse_torchscript` inspects the zip first and refuses it.
"""

from __future__ import annotations

import collections
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError

# (module, name) pairs that are resolved to the real object; all are data constructors without side effects
_ALLOWED: dict[tuple[str, str], Any] = {
    ("torch._utils", "_rebuild_tensor_v2"): torch._utils._rebuild_tensor_v2,
    ("torch._utils", "_rebuild_tensor"): torch._utils._rebuild_tensor,
    ("torch._utils", "_rebuild_tensor_v3"): torch._utils._rebuild_tensor_v3,
    ("torch._utils", "_rebuild_parameter"): torch._utils._rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): torch._utils._rebuild_parameter_with_state,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch", "Size"): torch.Size,
    ("torch", "device"): torch.device,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "slice"): slice,
    ("builtins", "complex"): complex,
}

# dtypes a checkpoint may name as ``torch.<name>``: a fixed list, so find_class never looks up arbitrary attributes
# of ``torch`` (which would import heavy submodules on demand)
_DTYPE_NAMES = (
    "float16",
    "half",
    "bfloat16",
    "float32",
    "float",
    "float64",
    "double",
    "complex32",
    "chalf",
    "complex64",
    "cfloat",
    "complex128",
    "cdouble",
    "uint8",
    "int8",
    "int16",
    "short",
    "int32",
    "int",
    "int64",
    "long",
    "bool",
    "uint16",
    "uint32",
    "uint64",
    "float8_e4m3fn",
    "float8_e5m2",
)
_ALLOWED.update(
    {("torch", n): getattr(torch, n) for n in _DTYPE_NAMES if isinstance(getattr(torch, n, None), torch.dtype)}
)


class Placeholder:
    """Inert stand-in for any class or function the checkpoint names but we do not trust.

    Calling it, instantiating it, setting its state or filling it like a container only records the data
    (``args``, ``kwargs``, ``state``, ``items``); nothing is imported or executed.
    """

    module: str = "?"
    qualname: str = "?"

    def __new__(cls, *args: Any, **kwargs: Any) -> "Placeholder":
        obj = object.__new__(cls)
        obj.__dict__.update(args=args, kwargs=kwargs, state=None, items={}, list_items=[])
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # noqa: D401 - records only
        pass

    def __setstate__(self, state: Any) -> None:
        self.__dict__["state"] = state

    def __setitem__(self, key: Any, value: Any) -> None:
        self.__dict__["items"][key] = value

    def append(self, value: Any) -> None:
        self.__dict__["list_items"].append(value)

    def extend(self, values: Any) -> None:
        self.__dict__["list_items"].extend(values)

    def __repr__(self) -> str:
        return f"<placeholder for {self.module}.{self.qualname}>"


_PLACEHOLDER_TYPES: dict[tuple[str, str], type] = {}


def placeholder_type(module: str, name: str) -> type:
    """The (cached) inert placeholder class standing for ``module.name``."""
    key = (module, name)
    if key not in _PLACEHOLDER_TYPES:
        _PLACEHOLDER_TYPES[key] = type(
            f"Placeholder[{module}.{name}]", (Placeholder,), {"module": module, "qualname": name}
        )
    return _PLACEHOLDER_TYPES[key]


def _inert_reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """Stand-in for ``copyreg._reconstructor``: never calls ``base``'s constructor."""
    if isinstance(cls, type) and issubclass(cls, Placeholder):
        return cls(state)
    return placeholder_type("copyreg", "_reconstructor")(cls, base, state)


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only allowlisted globals; everything else becomes a :class:`Placeholder`."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "copyreg" and name == "_reconstructor":
            return _inert_reconstructor
        if module in ("builtins", "__builtin__") and name == "object":
            return object
        return placeholder_type(module, name)


class _SafePickleModule:
    """Duck-typed ``pickle`` module handed to ``torch.load`` (it subclasses ``Unpickler`` and calls ``load``)."""

    __name__ = "siu3r_safe_pickle"
    Unpickler = RestrictedUnpickler
    UnpicklingError = pickle.UnpicklingError

    @staticmethod
    def load(file, **kwargs):  # used by torch's legacy (non-zip) format
        return RestrictedUnpickler(file, **kwargs).load()


def safe_torch_load(path: str | Path, map_location: str | torch.device = "cpu", mmap: bool = True) -> Any:
    """Load a ``torch.save`` file without executing pickled code.

    Args:
        path: checkpoint path (zip format from ``torch.save``; legacy format also read, without mmap).
        map_location: device for the tensors.
        mmap: memory-map the tensor data (zip format only) so large checkpoints are not copied into RAM.

    Returns:
        The unpickled object; unknown classes appear as :class:`Placeholder` instances.

    Raises:
        CheckpointError: the file cannot be read as a torch checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(path, "is a directory, expected a checkpoint file")
    try:
        is_zip = _is_zip(path)
    except OSError as exc:
        raise CheckpointError(path, f"cannot read ({exc.strerror or exc})") from None
    if is_zip:
        refuse_torchscript(path)
    try:
        use_mmap = mmap and is_zip
        return torch.load(
            path, map_location=map_location, pickle_module=_SafePickleModule, weights_only=False, mmap=use_mmap
        )
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad file for the user
        raise CheckpointError(path, f"cannot read as a PyTorch checkpoint ({type(exc).__name__}: {exc})") from exc


# Members that only TorchScript / mobile archives have (relative to the archive's top folder): torch.load
# dispatches to torch.jit.load on ``constants.pkl``; ``code/`` holds the TorchScript source it would run.
_TORCHSCRIPT_FILES = ("constants.pkl", "bytecode.pkl", ".data/version")
_TORCHSCRIPT_DIRS = ("code", "extra", "constants")


def refuse_torchscript(path: str | Path) -> None:
    """Raise CheckpointError when the zip at ``path`` is a TorchScript archive (or cannot be inspected).

    Decided from the zip's member names alone (Python's zipfile and torch's own reader), before anything in it is
    unpickled or run.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CheckpointError(path, f"corrupt or truncated zip checkpoint ({exc})") from None
    try:  # the exact record list torch.load consults (it may differ from zipfile's for a crafted file)
        names += list(torch._C.PyTorchFileReader(str(path)).get_all_records())
    except Exception as exc:  # noqa: BLE001 - torch cannot read it either: refuse rather than guess
        raise CheckpointError(path, f"corrupt or truncated zip checkpoint ({type(exc).__name__}: {exc})") from None
    for name in names:
        parts = name.replace("\\", "/").split("/")
        rel = "/".join(parts[1:]) if len(parts) > 1 else name
        if (
            rel in _TORCHSCRIPT_FILES
            or name in _TORCHSCRIPT_FILES
            or parts[-1] in ("constants.pkl", "bytecode.pkl")
            or any(p in _TORCHSCRIPT_DIRS for p in parts[1:-1])
            or (len(parts) > 1 and parts[0] in _TORCHSCRIPT_DIRS)
        ):
            raise CheckpointError(
                path,
                "is a TorchScript archive (it contains code); refusing to load it. "
                "Use a torch.save state dict, a Lightning .ckpt or a .safetensors file",
            )


def _is_zip(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(4) == b"PK\x03\x04"
