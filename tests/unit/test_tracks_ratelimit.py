"""The rate-limited logger lets one record per key and interval through and counts the rest."""

from __future__ import annotations

import logging

import pytest

from companion.ratelimit import RateLimitedLogger


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def test_one_record_per_key_and_interval_then_a_count_of_the_suppressed(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = FakeClock()
    log = RateLimitedLogger(logging.getLogger("t.rl"), interval_s=5.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="t.rl"):
        assert log.warning_for("not_json", "bad %s", 1)
        assert not log.warning_for("not_json", "bad %s", 2)
        assert log.warning_for("oversize", "big %d", 9)  # another key is independent
        clock.t_s = 4.9
        assert not log.warning_for("not_json", "bad %s", 3)
        assert log.suppressed_total == 2
        clock.t_s = 5.0
        assert log.warning_for("not_json", "bad %s", 4)
    assert [r.getMessage() for r in caplog.records] == [
        "bad 1",
        "big 9",
        "bad 4 (2 similar suppressed)",
    ]
    assert log.suppressed_total == 0


def test_a_negative_interval_is_refused() -> None:
    with pytest.raises(ValueError, match="interval_s"):
        RateLimitedLogger(logging.getLogger("t"), interval_s=-1.0)


def test_the_repeat_filter_passes_a_burst_of_identical_records_then_counts_the_rest() -> None:
    from companion.ratelimit import RepeatFilter

    clock = FakeClock()
    flt = RepeatFilter(interval_s=10.0, burst=2, clock=clock)

    def record(msg: str, *args: object, level: int = logging.WARNING) -> logging.LogRecord:
        return logging.LogRecord("t.rf", level, __file__, 1, msg, args, None)

    passed = [flt.filter(record("link %s lost", "tcp")) for _ in range(5)]
    assert passed == [True, True, False, False, False]
    assert flt.filter(record("link %s lost", "udp"))  # another text is another key
    assert flt.filter(record("link %s lost", "tcp", level=logging.ERROR))  # so is another level
    clock.t_s = 10.0
    again = record("link %s lost", "tcp")
    assert flt.filter(again)
    assert again.getMessage() == "link tcp lost (3 identical suppressed)"
    assert flt.filter(record("link %s lost", "tcp"))
    assert not flt.filter(record("link %s lost", "tcp"))


def test_a_burst_below_one_is_refused() -> None:
    from companion.ratelimit import RateLimiter

    with pytest.raises(ValueError, match="burst"):
        RateLimiter(1.0, burst=0)
