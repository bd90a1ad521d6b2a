"""The plant's sample clocks (ROS-free): paced wall-clock bound and realtime deadlines."""
import pytest

from svm_friction_ros.loop_clock import DeadlineClock, PacedClock

MS = 1_000_000


def test_paced_clock_bounds_each_sample_by_the_real_time_factor():
    clock = PacedClock(MS, real_time_factor=0.5)
    clock.start(0, now_ns=10 * MS)
    assert [clock.due_ns(k) for k in range(4)] == [10 * MS, 12 * MS, 14 * MS, 16 * MS]


def test_paced_clock_at_factor_zero_is_always_due():
    clock = PacedClock(MS, real_time_factor=0.0)
    clock.start(0, now_ns=5 * MS)
    assert clock.due_ns(1000) == 5 * MS
    clock.published(1000, now_ns=60_000 * MS)       # never "behind"
    assert clock.restarts == 0


def test_paced_clock_makes_up_short_delays_but_not_a_long_stall():
    clock = PacedClock(MS, real_time_factor=1.0, max_lag_ns=100 * MS)
    clock.start(0, now_ns=0)
    clock.published(10, now_ns=60 * MS)             # 50 ms late: the next samples catch up
    assert clock.due_ns(11) == 11 * MS and clock.restarts == 0
    clock.published(11, now_ns=500 * MS)            # a 489 ms stall: pace from here
    assert clock.restarts == 1
    assert clock.due_ns(12) == 501 * MS


def test_paced_clock_new_factor_applies_from_the_current_sample():
    clock = PacedClock(MS, real_time_factor=1.0)
    clock.start(0, now_ns=0)
    clock.set_real_time_factor(2.0, index=100, now_ns=100 * MS)
    assert clock.due_ns(102) == 101 * MS


def test_deadline_clock_has_no_drift_while_on_time():
    clock = DeadlineClock(MS)
    clock.start(0)
    finished = []
    for k in range(1, 6):
        assert clock.remaining_ns(k * MS) == 0
        finished.append(clock.advance(k * MS + MS // 2))   # each sample takes half a period
    assert finished == [False] * 5 and clock.next_ns == 6 * MS


def test_deadline_clock_skip_resumes_from_when_the_late_sample_finished():
    """The executor then has a whole period to serve what waited during the overrun."""
    clock = DeadlineClock(MS, "skip")
    clock.start(0)
    assert clock.advance(finished_ns=7 * MS + 300) is True
    assert clock.next_ns == 8 * MS + 300


def test_deadline_clock_catch_up_keeps_the_grid():
    clock = DeadlineClock(MS, "catch_up")
    clock.start(0)
    assert clock.advance(finished_ns=7 * MS) is True
    assert clock.next_ns == 2 * MS


def test_deadline_clock_refuses_an_unknown_policy():
    with pytest.raises(ValueError, match="skip, catch_up"):
        DeadlineClock(MS, "wait")
