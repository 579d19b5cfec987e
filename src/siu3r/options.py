"""Options declared once (``siu3r_core.options``): the option dataclasses of the export formats and of the jobs,
and the helpers a front end builds its controls with. Light: importing this imports neither numpy nor torch."""
from siu3r_core.eval_options import ReportOptions
from siu3r_core.export_options import (
    FORMAT_OPTIONS,
    FORMATS,
    ColmapOptions,
    InstanceMeshesOptions,
    InstancesOptions,
    MeshOptions,
    NerfstudioOptions,
    PlyDcOptions,
    PlyOptions,
    PointsOptions,
    format_options,
)
from siu3r_core.infer_options import FramingOptions, IntrinsicsSpec
from siu3r_core.options import check_choices, choices, choices_text, option_fields, options_from
from siu3r_core.precision import PRECISIONS, Precision, check_precision

__all__ = ["FORMAT_OPTIONS", "FORMATS", "ColmapOptions", "InstanceMeshesOptions", "InstancesOptions", "MeshOptions",
           "NerfstudioOptions", "PlyDcOptions", "PlyOptions", "PointsOptions", "format_options", "check_choices",
           "choices", "choices_text", "option_fields", "options_from", "FramingOptions", "IntrinsicsSpec",
           "PRECISIONS", "Precision", "check_precision", "ReportOptions"]
