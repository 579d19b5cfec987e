"""The browser viewer (``siu3r view``; needs the optional viser package, the ``[viewer]`` extra)."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.viewer": ("SceneViewer", "load_viewer_data", "viser_available", "VIEWER_INSTALL_HINT"),
}
lazy_module(__name__, EXPORTS, globals())
