"""The options of an evaluation's report, declared once (``siu3r eval`` builds its flags from them).

Light on purpose (no numpy, no torch): ``siu3r eval --help`` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .options import Literal, check_choices, option

Protocol = Literal["corrected", "official"]
ViewSet = Literal["context", "novel", "all"]


@dataclass(frozen=True)
class ReportOptions:
    """Which of the computed results is reported: both protocols and every view set are always computed."""

    protocol: Protocol = option("corrected", "Both are computed; this picks the one printed:")
    views: ViewSet = option("all")  # the help is the choices

    def __post_init__(self) -> None:
        check_choices(self)

    @property
    def protocols(self) -> tuple[str, ...]:
        """Every protocol, the reported one first (the order ``EvalOptions.protocols`` takes)."""
        return (self.protocol,) + tuple(p for p in ("corrected", "official") if p != self.protocol)

    def reported(self, results: dict) -> dict:
        """What the report shows of one protocol's ``results``: the authors' table for the official protocol,
        else the chosen views' metrics."""
        from .metrics.report import authors_results, select_views

        return authors_results(results) if self.protocol == "official" else select_views(results, self.views)
