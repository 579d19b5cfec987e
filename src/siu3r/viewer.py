"""The browser viewer (``siu3r view``; needs the optional viser package, the ``[viewer]`` extra)."""
from ._lazy import lazy_exports

_EXPORTS = {
    "SceneViewer": ("siu3r_core.viewer", "SceneViewer"),
    "load_viewer_data": ("siu3r_core.viewer", "load_viewer_data"),
    "viser_available": ("siu3r_core.viewer", "viser_available"),
    "VIEWER_INSTALL_HINT": ("siu3r_core.viewer", "VIEWER_INSTALL_HINT"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
