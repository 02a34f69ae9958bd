"""``arcas eval-tracking --scene busy --seeds 1-3``: MOT metrics of the chain against simulator truth."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from arcas.eval_cli import Evaluate, run_evaluation
from simulator.scene import Scene


def _evaluate() -> Evaluate:
    from evaluation.tracking import evaluate  # motmetrics is a dev dependency
    from services.tracker.core import TrackerSettingsCore

    def run(
        scene: Scene,
        seeds: list[int],
        duration_s: float,
        paper_filter: bool = False,
        tick: Callable[[], object] = lambda: None,
    ) -> dict[str, object]:
        settings = TrackerSettingsCore().paper_filter() if paper_filter else None
        return evaluate(scene, seeds, duration_s, settings=settings, tick=tick)

    return run


def main(argv: Sequence[str] | None = None) -> int:
    flags = {
        "paper_filter": "the paper's constant-velocity filter alone (no heading constraint or manoeuvre gain)"
    }
    return run_evaluation("arcas eval-tracking", __doc__ or "", argv, _evaluate, flags)
