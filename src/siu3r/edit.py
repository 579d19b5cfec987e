"""Exact 3D edits of a bundle (``siu3r edit``): ``run(op, bundle, selection, options)`` does one whole edit; the
steps are public too: select instances, then remove, recolor, move, extract, duplicate or refill them, and
``finish`` writes the edited bundle with its history. The option classes are light (no torch)."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.edit": (
        "run",
        "Selection",
        "EditResult",
        "select",
        "remove",
        "recolor",
        "move",
        "extract",
        "duplicate",
        "refill",
        "refill_images",
        "refill_checkpoint",
        "finish",
        "default_out",
        "parse_hex_color",
        "floor_plane",
    ),
    "siu3r_core.edit_options": (
        "OPERATIONS",
        "OPERATION_OPTIONS",
        "INPAINT_METHODS",
        "PIVOTS",
        "SelectionOptions",
        "RemoveOptions",
        "RecolorOptions",
        "MoveOptions",
        "ExtractOptions",
        "DuplicateOptions",
    ),
}
lazy_module(__name__, EXPORTS, globals())
