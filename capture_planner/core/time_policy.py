"""One time policy for every stamped input of the loop (sim time, seconds).

A message's stamp is compared with the receiving node's clock *before* the message is used:

* more than ``time.max_future`` ahead of the clock: rejected (``FUTURE``).  A stamp from the
  future cannot be a measurement; accepting it would move the node's notion of "latest" so far
  ahead that every real message after it looks like time going backwards (one message 1000 s
  ahead used to stop the capture).  The allowance covers the lag of a node's clock behind the
  simulator's (``/clock`` delivery) at a high real-time factor.
* more than the age limit behind the clock: rejected (``STALE``);
* behind the latest accepted stamp of the same stream: rejected (``BACKWARDS``), see
  :class:`LatestStamp`; a rejected stamp never moves "latest".

Trajectories (``header.stamp`` = start time) must start no later than
``time.max_trajectory_lead`` after the clock (``check_trajectory_start``).  Predictions carry
the capture time t_f as their stamp: the caller passes its own ``max_future`` for them.

The clock not yet started (sim time 0 before the first ``/clock``) is a clock like any other:
stamps are judged against 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

TIME_POLICY_KEYS = ("time.max_future", "time.max_age", "time.max_trajectory_lead")
"""The schema keys of the policy (``TimePolicy`` field = the part after ``time.``)."""


class StampVerdict(StrEnum):
    """Outcome of a stamp check (programs read this, not the reason text)."""

    OK = "ok"
    FUTURE = "future"
    STALE = "stale"
    BACKWARDS = "backwards"
    INVALID = "invalid"  # NaN/inf or negative


@dataclass(frozen=True)
class StampCheck:
    """A verdict with the numbers behind it and a reason naming the topic."""

    verdict: StampVerdict
    topic: str
    stamp: float
    now: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.verdict is StampVerdict.OK


@dataclass(frozen=True)
class TimePolicy:
    """Bounds on stamps against the node clock [s, sim time]: ``max_future`` ahead, ``max_age``
    behind, ``max_trajectory_lead`` for the start of a trajectory."""

    max_future: float
    max_age: float
    max_trajectory_lead: float

    @classmethod
    def from_scenario(cls, scenario: Any) -> TimePolicy:
        return cls(**{key.split(".")[1]: float(scenario[key]) for key in TIME_POLICY_KEYS})

    def check(self, topic: str, stamp: float, now: float, *, max_future: float | None = None,
              max_age: float | None = None) -> StampCheck:
        """Judge one stamp against the clock ``now`` (``max_future``/``max_age`` override the
        policy's bounds for this stream)."""
        ahead = self.max_future if max_future is None else max_future
        age = self.max_age if max_age is None else max_age
        if not math.isfinite(stamp) or stamp < 0.0:
            return StampCheck(StampVerdict.INVALID, topic, stamp, now,
                              f"{topic}: stamp {stamp!r} is not a valid time")
        if stamp > now + ahead:
            return StampCheck(StampVerdict.FUTURE, topic, stamp, now,
                              f"{topic}: stamp {stamp:.3f} s is {stamp - now:.3f} s ahead of the "
                              f"node clock {now:.3f} s (limit {ahead:g} s, time.max_future)")
        if stamp < now - age:
            return StampCheck(StampVerdict.STALE, topic, stamp, now,
                              f"{topic}: stamp {stamp:.3f} s is {now - stamp:.3f} s behind the "
                              f"node clock {now:.3f} s (limit {age:g} s)")
        return StampCheck(StampVerdict.OK, topic, stamp, now)

    def check_trajectory_start(self, topic: str, start: float, now: float,
                               earliest_start: float = 0.0) -> StampCheck:
        """A trajectory must start within ``max_trajectory_lead`` of ``max(now, earliest_start)``
        (a capture plan made during the observation starts at t0; ``earliest_start`` = t0) and
        not be older than ``max_age``."""
        lead = max(earliest_start - now, 0.0) + self.max_trajectory_lead
        c = self.check(topic, start, now, max_future=lead)
        if c.verdict is StampVerdict.FUTURE:
            return StampCheck(StampVerdict.FUTURE, topic, start, now,
                              f"{topic}: trajectory starts at {start:.3f} s, {start - now:.3f} s "
                              f"after the node clock {now:.3f} s (limit {lead:g} s: "
                              "time.max_trajectory_lead after max(clock, t0))")
        return c


class LatestStamp:
    """The latest accepted stamp of one input stream: only stamps the policy accepts move it, and
    a stamp behind it is ``BACKWARDS``."""

    def __init__(self, policy: TimePolicy, topic: str, *, max_future: float | None = None,
                 max_age: float | None = None) -> None:
        self.policy, self.topic = policy, topic
        self.max_future, self.max_age = max_future, max_age
        self.latest: float | None = None

    def accept(self, stamp: float, now: float) -> StampCheck:
        """Check a stamp; on OK it becomes the latest."""
        c = self.policy.check(self.topic, stamp, now, max_future=self.max_future,
                              max_age=self.max_age)
        if not c.ok:
            return c
        if self.latest is not None and stamp < self.latest:
            return StampCheck(StampVerdict.BACKWARDS, self.topic, stamp, now,
                              f"{self.topic}: stamp {stamp:.3f} s is before the latest accepted "
                              f"{self.latest:.3f} s")
        self.latest = stamp
        return c


__all__ = ["TIME_POLICY_KEYS", "LatestStamp", "StampCheck", "StampVerdict", "TimePolicy"]
