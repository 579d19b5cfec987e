"""Models and data by name (``siu3r download`` / ``siu3r models``): the registry, downloads, name resolution."""
from ._lazy import lazy_exports

_EXPORTS = {
    "download": ("siu3r_core.download", "download"),
    "lookup": ("siu3r_core.download", "lookup"),
    "entries": ("siu3r_core.download", "entries"),
    "status": ("siu3r_core.download", "status"),
    "resolve_checkpoint": ("siu3r_core.download", "resolve_checkpoint"),
    "default_data_dir": ("siu3r_core.download", "default_data_dir"),
    "DownloadError": ("siu3r_core.download", "DownloadError"),
    "NetworkError": ("siu3r_core.download", "NetworkError"),
    "DiskFullError": ("siu3r_core.download", "DiskFullError"),
    "DownloadBusyError": ("siu3r_core.download", "DownloadBusyError"),
    "human_bytes": ("siu3r_core.download", "human_bytes"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
