"""Exact 3D edits of a bundle (``siu3r edit``): select instances, then remove, recolor, move, extract, duplicate or
refill them, and ``finish`` writes the edited bundle with its history."""
from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.edit": ("Selection", "EditResult", "select", "remove", "recolor", "move", "extract", "duplicate",
                        "refill", "refill_images", "refill_checkpoint", "finish", "default_out", "parse_hex_color", "floor_plane",
                        "INPAINT_METHODS"),
}
lazy_module(__name__, EXPORTS, globals())
