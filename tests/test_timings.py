from shared.service.timings import Timings


def test_summary_is_p50_p90_of_the_window_only() -> None:
    timings = Timings(window=10)
    assert timings.summary() is None
    for value in range(100):  # only the last ten (90..99) stay
        timings.add(float(value))
    assert len(timings) == 10
    assert timings.summary() == {"p50": 94.5, "p90": 98.1}
