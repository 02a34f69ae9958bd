"""Two edge boxes joined by a lossy link (network namespaces): across it, and through a cut of it."""

from __future__ import annotations

import pytest

from arcas.bench import two_boxes
from arcas.testbed import why_not_available

pytestmark = pytest.mark.slow

REASON = why_not_available()


@pytest.mark.skipif(REASON is not None, reason=f"two boxes cannot be made here: {REASON}")
def test_hazards_cross_two_boxes_go_stale_when_the_link_is_cut_and_flow_again_when_it_heals() -> None:
    result = two_boxes.run(duration_s=6.0, cut_s=3.0, after_s=4.0)
    assert result["revolutions_timed"] >= 30, result  # about 10 a second crossed the link
    assert result["e2e_p50_ms"] is not None and result["e2e_p50_ms"] < 100.0, result
    assert result["stale_after_cut_s"] is not None and result["stale_after_cut_s"] < 0.5, result
    assert result["fresh_after_heal_s"] is not None and result["fresh_after_heal_s"] < 2.0, result
    assert result["services_died"] == [], result
    # Nothing left queued: after the heal the data is as young as before the cut.
    assert result["data_age_after_heal_p50_s"] < result["data_age_before_cut_p50_s"] + 0.05, result
