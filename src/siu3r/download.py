"""Models and data by name (``siu3r download`` / ``siu3r models``): the registry, downloads, name resolution."""

from ._lazy import lazy_module

EXPORTS = {
    "siu3r_core.download": (
        "download",
        "download_all",
        "lookup",
        "entries",
        "status",
        "resolve_checkpoint",
        "default_data_dir",
        "DownloadError",
        "NetworkError",
        "DiskFullError",
        "DownloadBusyError",
        "human_bytes",
    ),
    "siu3r_core.download_options": ("DownloadOptions",),
}
lazy_module(__name__, EXPORTS, globals())
