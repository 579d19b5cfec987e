"""Evaluation (``siu3r eval``): run a model on validation pairs, score a prediction directory, report tables."""
from ._lazy import lazy_exports

_EXPORTS = {
    "evaluate": ("siu3r_core.evaluate", "evaluate"),
    "EvalOptions": ("siu3r_core.evaluate", "EvalOptions"),
    "shard_info": ("siu3r_core.evaluate", "shard_info"),
    "join_ranks": ("siu3r_core.evaluate", "join_ranks"),
    "score_prediction_dir": ("siu3r_core.prediction_dirs", "score_prediction_dir"),
    "authors_results": ("siu3r_core.metrics.report", "authors_results"),
    "render_table1": ("siu3r_core.metrics.report", "render_table1"),
    "select_views": ("siu3r_core.metrics.report", "select_views"),
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
