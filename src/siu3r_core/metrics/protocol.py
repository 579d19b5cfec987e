"""Evaluation protocols: ``official`` (the authors' evaluator, quirks included) and ``corrected``.

Each quirk of the authors' evaluator (reference §7 and §11.10) is one documented switch, so a
report can say exactly which behaviour produced a number. ``OFFICIAL`` reproduces the authors'
``results.json`` on the same predictions; ``CORRECTED`` (the default) fixes every quirk.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import BadInputError


@dataclass(frozen=True)
class Protocol:
    """Switches of the metric protocol (True = the authors' behaviour).

    Attributes:
        name: ``official`` or ``corrected`` (or a custom name).
        psnr_range_is_gt_max: PSNR peak = max(gt) per image (torchmetrics ``data_range=None`` with states
            starting at 0) instead of 1.0.
        ssim_range_from_data: SSIM data range = max(range(pred), range(gt)) per image instead of 1.0.
        absent_classes_as_zero: mIoU and PQ are np.mean over all K classes, classes absent from both
            prediction and GT counting as 0; otherwise the mean runs over classes that occur.
        void_gt_counts_as_fp: mIoU counts predicted class k on GT-unlabeled pixels as a false positive of
            k; otherwise GT-unlabeled pixels are ignored (standard ``ignore_index``).
        target_includes_context: "target" (novel-view) metrics include the context views; otherwise they
            use only the target views that are not context views.
        depth_png: depth goes through the authors' 16-bit millimetre PNG (x DEPTH_SCALE = 1000, int truncation, clip
            to 0..65535) before the fit; the prediction is first multiplied by ``depth_render_scale``, so it
            saturates at 65.535 / depth_render_scale model units (6.55 for the authors' x10 renderer).
        depth_fit_float32: the scale-and-shift fit runs in float32 (the authors' tensors); otherwise in float64,
            which also makes it independent of BLAS memory-alignment effects.
        depth_render_scale: the authors' renderer scales the scene by 10 before rendering depth.
        rgb_uint8_trunc: rgb goes through ``(x * 255).astype(uint8)`` (truncation, not rounding) for both
            the rendering and the GT, as the authors' PNG writer does.
        miou_float32_counts: mIoU intersection/union states are float32 (the authors' ``torch.zeros``), so
            dataset-level counts above 2^24 round; otherwise exact int64 counts.
        text_miou: report text-referred mIoU_t (the authors' evaluator has none).
        map_float32_iou_thresholds: COCO IoU thresholds built like torchmetrics (float32 linspace: 0.8
            becomes 0.800000011920929) instead of pycocotools' float64 ones.
        map_skip_images_without_gt: samples without any GT thing instance are dropped from mAP, with their
            false positives (torchmetrics skips images without masks); otherwise they count.
        strict_segments: a predicted instance id missing from the segments table (``pred.json``) is an error
            (the authors' evaluator fails there); otherwise it takes its first pixel's class and score 1.
        authors_output_format: one-element lists in the mAP dict become scalars, as torchmetrics squeezes them.
    """

    name: str
    psnr_range_is_gt_max: bool
    ssim_range_from_data: bool
    absent_classes_as_zero: bool
    void_gt_counts_as_fp: bool
    target_includes_context: bool
    depth_png: bool
    depth_fit_float32: bool
    depth_render_scale: float
    rgb_uint8_trunc: bool
    miou_float32_counts: bool
    text_miou: bool
    map_float32_iou_thresholds: bool
    map_skip_images_without_gt: bool
    strict_segments: bool
    authors_output_format: bool

    def to_json(self) -> dict:
        return asdict(self)


OFFICIAL = Protocol(
    name="official",
    psnr_range_is_gt_max=True,
    ssim_range_from_data=True,
    absent_classes_as_zero=True,
    void_gt_counts_as_fp=True,
    target_includes_context=True,
    depth_png=True,
    depth_fit_float32=True,
    depth_render_scale=10.0,
    rgb_uint8_trunc=True,
    miou_float32_counts=True,
    text_miou=False,
    map_float32_iou_thresholds=True,
    map_skip_images_without_gt=True,
    strict_segments=True,
    authors_output_format=True,
)

CORRECTED = Protocol(
    name="corrected",
    psnr_range_is_gt_max=False,
    ssim_range_from_data=False,
    absent_classes_as_zero=False,
    void_gt_counts_as_fp=False,
    target_includes_context=False,
    depth_png=False,
    depth_fit_float32=False,
    depth_render_scale=1.0,
    rgb_uint8_trunc=False,
    miou_float32_counts=False,
    text_miou=True,
    map_float32_iou_thresholds=False,
    map_skip_images_without_gt=False,
    strict_segments=False,
    authors_output_format=False,
)

PROTOCOLS = {"official": OFFICIAL, "corrected": CORRECTED}
DEFAULT_PROTOCOL = "corrected"


def get_protocol(name: str | Protocol) -> Protocol:
    """``"official"`` / ``"corrected"`` -> the protocol; a Protocol passes through."""
    if isinstance(name, Protocol):
        return name
    try:
        return PROTOCOLS[str(name).strip().lower()]
    except KeyError:
        raise BadInputError(None, f"unknown protocol {name!r} (choose from {', '.join(PROTOCOLS)})") from None
