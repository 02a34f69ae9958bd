import threading
import time

from shared.bus import Inbox, RawSample


def sample(sub: str, i: int) -> RawSample:
    return RawSample(sub, f"k/{sub}", bytes([i]), time.time())


def test_a_full_queue_drops_the_oldest_and_counts_it() -> None:
    inbox = Inbox()
    inbox.add_queue("a", depth=3)
    for i in range(5):
        inbox.push(sample("a", i))
    got = [inbox.get(0.01) for _ in range(4)]
    assert [s.payload[0] for s in got if s] == [2, 3, 4]
    assert got[-1] is None
    assert inbox.dropped() == {"a": 2}


def test_round_robin_so_a_busy_topic_cannot_starve_another() -> None:
    inbox = Inbox()
    inbox.add_queue("busy", depth=100)
    inbox.add_queue("quiet", depth=100)
    for i in range(50):
        inbox.push(sample("busy", i))
    inbox.push(sample("quiet", 0))
    first_two = {inbox.get(0.01).subscription for _ in range(2)}  # type: ignore[union-attr]
    assert first_two == {"busy", "quiet"}


def test_close_wakes_a_waiting_consumer() -> None:
    inbox = Inbox()
    inbox.add_queue("a", depth=1)
    result: list[object] = []
    t = threading.Thread(target=lambda: result.append(inbox.get(10.0)))
    t.start()
    time.sleep(0.05)
    started = time.monotonic()
    inbox.close()
    t.join(2.0)
    assert result == [None] and time.monotonic() - started < 1.0
