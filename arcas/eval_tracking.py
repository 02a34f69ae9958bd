"""``arcas eval-tracking --scene busy --seeds 1-3``: MOT metrics of the chain against simulator truth."""

from __future__ import annotations

from collections.abc import Sequence

from arcas.eval_cli import Evaluate, run_evaluation


def _evaluate() -> Evaluate:
    from services.tracker.evaluation import evaluate  # motmetrics is a dev dependency

    return evaluate


def main(argv: Sequence[str] | None = None) -> int:
    return run_evaluation("arcas eval-tracking", __doc__ or "", argv, _evaluate)
