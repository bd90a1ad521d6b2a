"""
The servo loop's timing and bookkeeping, free of ROS, so it is unit-tested on its own.

The nodes are shells around these: the plant's sample clocks and its held-command policy, the
loop statistics and their histograms, and the player's playback clock.

paced (the default) — the plant is the time master, as a simulator is: sample k+1 is integrated
only once the command answering sample k has arrived, and never before the wall-clock time
start + (k+1)·T / real_time_factor. Every command is fresh whatever the machine does; a slow
machine slows the emulated time down instead of opening the loop. real_time_factor 0 runs as
fast as the loop answers.

realtime — a wall-clock deadline every T, like a real amplifier; a command that is late is
stale and the previous one is held. For latency studies, with a realtime priority on a quiet
machine.
"""
from __future__ import annotations

from collections import deque
from concurrent.futures import Future
import math
import threading
import time
from typing import NamedTuple

import numpy as np

CLOCK_MODES = ("paced", "realtime")
# Paced: a stall longer than this (the process descheduled, a burst of load) is not made up by
# running samples back to back; the clock restarts from the stalled sample instead.
MAX_PACED_LAG_NS = 100_000_000


class PacedClock:
    """Earliest wall-clock time (ns, monotonic) at which each sample may be published."""

    def __init__(self, period_ns: int, real_time_factor: float,
                 max_lag_ns: int = MAX_PACED_LAG_NS):
        self.period_ns = period_ns
        self.real_time_factor = real_time_factor
        self.max_lag_ns = max_lag_ns
        self._anchor_index = 0
        self._anchor_ns = 0
        self.restarts = 0        # stalls longer than max_lag_ns

    def start(self, index: int, now_ns: int) -> None:
        """Sample `index` is published now; later ones are paced from here."""
        self._anchor_index, self._anchor_ns = index, now_ns

    def set_real_time_factor(self, real_time_factor: float, index: int, now_ns: int) -> None:
        """Apply a new factor from sample `index`, published at `now_ns`."""
        self.real_time_factor = real_time_factor
        self.start(index, now_ns)

    def due_ns(self, index: int) -> int:
        """When sample `index` may be published (at once when the factor is 0)."""
        if self.real_time_factor <= 0.0:
            return self._anchor_ns
        wall_period = self.period_ns / self.real_time_factor
        return self._anchor_ns + round((index - self._anchor_index) * wall_period)

    def published(self, index: int, now_ns: int) -> None:
        """Sample `index` went out at `now_ns`; after a long stall, pace from here."""
        if self.real_time_factor > 0.0 and now_ns - self.due_ns(index) > self.max_lag_ns:
            self.restarts += 1
            self.start(index, now_ns)


class DeadlineClock:
    """
    Absolute deadlines t0 + k·T (no drift, unlike a periodic timer that loses late ticks).

    After an overrun — a whole period missed, the process not scheduled — `skip` resumes from the
    time the late sample *finished* (so the executor gets a period to serve what waited; a time
    read before the sample would leave none, and a machine behind would run samples back to back
    serving nothing), `catch_up` runs the missed samples at once, open loop.
    """

    POLICIES = ("skip", "catch_up")

    def __init__(self, period_ns: int, overrun: str = "skip"):
        if overrun not in self.POLICIES:
            raise ValueError(f"overrun policy must be one of {', '.join(self.POLICIES)}; got "
                             f"{overrun!r}")
        self.period_ns = period_ns
        self.overrun = overrun
        self.next_ns = 0

    def start(self, now_ns: int) -> None:
        self.next_ns = now_ns + self.period_ns

    def remaining_ns(self, now_ns: int) -> int:
        return self.next_ns - now_ns

    def advance(self, finished_ns: int) -> bool:
        """
        Record that the sample due at next_ns finished at `finished_ns`: set the next deadline.

        True when a whole period was missed.
        """
        self.next_ns += self.period_ns
        if finished_ns <= self.next_ns:
            return False
        if self.overrun == "skip":
            self.next_ns = finished_ns + self.period_ns
        return True


class ReceivedCommand(NamedTuple):
    index: int          # the sample whose state this command answers
    torque: float       # 0.0 for a non-finite command
    received_ns: int    # time.monotonic_ns() on arrival


class HeldCommand(NamedTuple):
    """What the realtime plant applies over one interval, and how fresh it was."""

    torque: float
    fresh: bool     # it answers the state published at the interval's start
    silent: bool    # no command yet, or none for longer than the watchdog timeout: zero torque
    age: int        # samples between the state it answers and the end of the interval (0: silent)


def held_command(latest: ReceivedCommand | None, sample_index: int, now_ns: int,
                 watchdog_ns: float) -> HeldCommand:
    """
    Return the command the realtime plant applies over the interval after `sample_index`.

    The latest one that arrived, whichever sample it answers (a real amplifier holds its last
    input), or zero torque once commands have been silent for the watchdog timeout.
    """
    silent = latest is None or now_ns - latest.received_ns > watchdog_ns
    if silent:
        return HeldCommand(0.0, False, True, 0)
    return HeldCommand(latest.torque, latest.index == sample_index, False,
                       sample_index + 1 - latest.index)


class StateGate:
    """
    Which states the controller answers, and why it ignores the others.

    One finite position and velocity, stamped after the last answered state (DDS may reorder; a
    replayed or restarted stream goes back) and at most `max_jump_ns` after it: one corrupt
    far-future stamp must not make every later state look out of order. `forget` after the
    plant was gone, so a restarted plant's stamps are accepted from wherever they start.
    """

    KINDS = ("wrong_length", "non_finite", "out_of_order", "stamp_jump")

    def __init__(self, max_jump_ns: int):
        self.max_jump_ns = max_jump_ns
        self.last_stamp_ns: int | None = None

    def refusal(self, stamp_ns: int, positions, velocities) -> tuple[str, str] | None:
        """Return (kind, detail) for a state not to answer, None for one to answer."""
        if len(positions) != 1 or len(velocities) != 1:
            return "wrong_length", (f"{len(positions)} positions and {len(velocities)} "
                                    "velocities, expected one each")
        if not (math.isfinite(positions[0]) and math.isfinite(velocities[0])):
            return "non_finite", f"position {positions[0]}, velocity {velocities[0]}"
        last = self.last_stamp_ns
        if last is not None and stamp_ns <= last:
            return "out_of_order", f"not after the last answered state {last * 1e-9:.6f} s"
        if last is not None and stamp_ns - last > self.max_jump_ns:
            return "stamp_jump", (f"{(stamp_ns - last) * 1e-9:.3f} s after the last answered "
                                  "state, more than max_stamp_jump")
        return None

    def answered(self, stamp_ns: int) -> None:
        self.last_stamp_ns = stamp_ns

    def forget(self) -> None:
        self.last_stamp_ns = None


# --- statistics ----------------------------------------------------------------------------------

class MicrosecondHistogram:
    """
    Durations in 1 µs bins up to a ceiling (above it: one overflow bin, and the exact max).

    Constant memory however long the run, so a 10-minute loop does not grow, and exact
    percentiles to 1 µs for the whole run or for a one-second window.
    """

    def __init__(self, ceiling_us: int = 20_000):
        self.counts = np.zeros(ceiling_us + 1, dtype=np.int64)
        self.maximum_us = 0.0

    def add(self, duration_ns: int) -> None:
        us = duration_ns * 1e-3
        self.counts[min(max(int(us), 0), self.counts.size - 1)] += 1
        if us > self.maximum_us:
            self.maximum_us = us

    def merge_into(self, total: "MicrosecondHistogram") -> None:
        total.counts += self.counts
        total.maximum_us = max(total.maximum_us, self.maximum_us)

    def reset(self) -> None:
        self.counts[:] = 0
        self.maximum_us = 0.0

    @property
    def count(self) -> int:
        return int(self.counts.sum())

    def percentile_us(self, q: float) -> float:
        """Upper edge of the bin holding the q-th percentile (NaN when empty)."""
        cumulative = np.cumsum(self.counts)
        if cumulative[-1] == 0:
            return math.nan
        index = int(np.searchsorted(cumulative, q / 100.0 * cumulative[-1]))
        return min(float(index + 1),
                   self.maximum_us) if index < self.counts.size - 1 else self.maximum_us

    def summary(self, prefix: str) -> dict:
        return {f"{prefix}_p50_us": self.percentile_us(50),
                f"{prefix}_p99_us": self.percentile_us(99),
                f"{prefix}_max_us": self.maximum_us if self.count else math.nan}


class LoopStatistics:
    """
    Per-sample loop figures for a one-second window and for the whole run.

    Histograms, not sample lists, so memory stays constant over long runs.
    """

    COUNTERS = ("samples", "commanded", "fresh", "bad_commands", "watchdog_samples",
                "command_timeouts", "overruns", "command_wait_ns")
    HISTOGRAMS = ("period", "jitter", "round_trip")

    def __init__(self):
        self._window = self._new_window()
        self.total = self._new_window()
        self.published = 0
        self.max_command_age_samples = 0

    @classmethod
    def _new_window(cls) -> dict:
        window = dict.fromkeys(cls.COUNTERS, 0)
        window.update({name: MicrosecondHistogram() for name in cls.HISTOGRAMS})
        return window

    def sample(self, period_ns: int | None, target_ns: int, commanded: bool, fresh: bool,
               watchdog: bool, command_age: int) -> None:
        """One integrated interval; `commanded`: a command had arrived at all by then."""
        window = self._window
        window["samples"] += 1
        window["commanded"] += commanded
        window["fresh"] += fresh
        window["watchdog_samples"] += watchdog
        if period_ns is not None:
            window["period"].add(period_ns)
            window["jitter"].add(abs(period_ns - target_ns))
        self.max_command_age_samples = max(self.max_command_age_samples, command_age)

    def count(self, name: str) -> None:
        self._window[name] += 1

    def round_trip(self, duration_ns: int) -> None:
        self._window["round_trip"].add(duration_ns)

    def waited(self, duration_ns: int) -> None:
        """Paced: how long the plant waited for a command (state published → command arrived)."""
        self._window["command_wait_ns"] += duration_ns

    def restart(self) -> None:
        """
        Forget everything so far.

        The run's figures then cover the controlled part only, not the seconds before a controller
        connected.
        """
        self._window, self.total = self._new_window(), self._new_window()
        self.max_command_age_samples = 0

    def roll_window(self) -> dict:
        """Close the current window: add it to the run totals and return it."""
        window, self._window = self._window, self._new_window()
        for name in self.COUNTERS:
            self.total[name] += window[name]
        for name in self.HISTOGRAMS:
            window[name].merge_into(self.total[name])
        return window

    @staticmethod
    def rates(window: dict, seconds: float, period_s: float) -> dict:
        """
        Return the figures of a window (or of the run's totals).

        Rate, real-time factor, fresh fraction, the fraction of the time spent waiting for
        commands, and timing percentiles.
        """
        commanded = window["commanded"]
        rate = window["samples"] / seconds if seconds > 0 else math.nan
        figures = {"achieved_rate_hz": rate, "real_time_factor": rate * period_s,
                   "fresh_command_fraction": window["fresh"] / commanded if commanded
                   else math.nan,
                   "command_wait_fraction": window["command_wait_ns"] * 1e-9 / seconds
                   if seconds > 0 else math.nan}
        figures.update(window["jitter"].summary("period_jitter"))
        figures["period_max_us"] = (window["period"].maximum_us if window["period"].count
                                    else math.nan)
        figures.update(window["round_trip"].summary("round_trip"))
        return figures

    def counters(self) -> dict:
        """Run totals up to the last closed window."""
        counters = {name: self.total[name] for name in self.COUNTERS}
        counters.update(published=self.published,
                        max_command_age_samples=self.max_command_age_samples)
        return counters


# --- playback ------------------------------------------------------------------------------------

class PlaybackClock:
    """
    Bag time ↔ wall time for the playback thread, steered from other threads.

    Steered through services and parameters; thread-safe and free of ROS.

    Bag time runs at `rate` × wall time from the last anchor (`jump`, a rate change, pause or
    resume). Paused, it stands still: after `resume` it continues from where it stood, so the
    remaining messages keep their recorded spacing (divided by the rate) instead of going out in
    a burst that makes up for the pause. `request_step` (play_next) hands the next message to the
    caller while paused. `now` is the wall clock in ns (injectable for tests).
    """

    def __init__(self, rate: float, paused: bool = False, now=time.monotonic_ns):
        self._changed = threading.Condition()
        self._now = now
        self._rate = rate
        self._paused = paused
        self._anchor_bag = 0
        self._anchor_wall = now()
        self._started = False   # the playback thread has reached its first message
        self._closed = False
        self._steps: deque[Future] = deque()

    def _bag_now(self) -> int:
        if self._paused:
            return self._anchor_bag
        return self._anchor_bag + int((self._now() - self._anchor_wall) * self._rate)

    def _anchor(self, bag_time: int) -> None:
        self._anchor_bag, self._anchor_wall = bag_time, self._now()
        self._changed.notify_all()

    def _due_wall(self, bag_time: int) -> float:
        return self._anchor_wall + (bag_time - self._anchor_bag) / self._rate

    @property
    def paused(self) -> bool:
        return self._paused

    def now(self) -> int:
        """Return the current bag time."""
        with self._changed:
            return self._bag_now()

    def jump(self, bag_time: int) -> None:
        """Bag time `bag_time` is now (the start of a pass, or a message play_next published)."""
        with self._changed:
            self._started = True
            self._anchor(bag_time)

    def set_rate(self, rate: float) -> None:
        """Keep the current bag time, continue at `rate`."""
        with self._changed:
            self._anchor(self._bag_now())
            self._rate = rate

    def pause(self) -> bool:
        """Stop bag time; False if it was already paused."""
        return self._set_paused(True)

    def resume(self) -> bool:
        """Let bag time run on from where it stood; False if it was not paused."""
        return self._set_paused(False)

    def toggle_paused(self) -> bool:
        """Pause if playing, resume if paused; the new state (True: paused)."""
        with self._changed:
            self._set_paused(not self._paused)
            return self._paused

    def _set_paused(self, paused: bool) -> bool:
        with self._changed:
            if self._paused == paused:
                return False
            self._anchor(self._bag_now())
            self._paused = paused
            return True

    def _seconds_until(self, bag_time: int | None) -> float:
        if self._paused:
            return math.inf
        if bag_time is None:
            return 0.0
        return (self._due_wall(bag_time) - self._now()) / 1e9

    def lateness_ns(self, bag_time: int) -> int:
        """How long after its due time `bag_time` is now (negative: early), paused or not."""
        with self._changed:
            return int(self._now() - self._due_wall(bag_time))

    def request_step(self) -> Future | str:
        """
        Make a play_next request for the playback thread; return it, or why there can be none.

        The Future's result is what was published, or None when the bag had nothing left.
        """
        with self._changed:
            if self._closed:
                return "playback has ended"
            if not self._paused:
                return "not paused"
            if not self._started:
                return "playback has not started yet"
            step = Future()
            self._steps.append(step)
            self._changed.notify_all()
            return step

    def wait_until(self, bag_time: int | None) -> Future | bool:
        """
        Block until `bag_time` is due (True), a play_next request takes it, or `close` (False).

        A play_next request returns its Future, to be given the result. `None` stands for the end
        of the bag: due at once when playing, never while paused (then only play_next requests
        come, to answer None).
        """
        with self._changed:
            while not self._closed:
                while self._steps:
                    step = self._steps.popleft()
                    if step.set_running_or_notify_cancel():   # not given up by its caller
                        return step
                remaining = self._seconds_until(bag_time)
                if remaining <= 0:
                    return True
                self._changed.wait(None if math.isinf(remaining) else remaining)
            return False

    def close(self) -> None:
        """End every wait; play_next requests still queued get None."""
        with self._changed:
            self._closed = True
            while self._steps:
                step = self._steps.popleft()
                if step.set_running_or_notify_cancel():
                    step.set_result(None)
            self._changed.notify_all()
