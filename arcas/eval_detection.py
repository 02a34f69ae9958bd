"""``arcas eval-detection --scene busy --seeds 1-3``: detection quality against simulator truth."""

from __future__ import annotations

from collections.abc import Sequence

from arcas.eval_cli import Evaluate, run_evaluation


def _evaluate() -> Evaluate:
    from evaluation.detection import evaluate

    return evaluate


def main(argv: Sequence[str] | None = None) -> int:
    return run_evaluation("arcas eval-detection", __doc__ or "", argv, _evaluate)
