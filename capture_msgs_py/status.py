"""Typed statuses of the suite: what programs read from ``/diagnostics`` (never the message text).

Every node status carries the value ``code`` (a :class:`StatusCode` of the core supervisor, or a
node-specific code below); the planner adds ``phase`` (:class:`Phase`) and, when holding,
``reason`` (:class:`HoldReason`); the simulator's capture report carries ``outcome`` (a
:class:`RunStatus`) and the capture metrics under the keys below.  Readiness is the lifecycle
state of a node (``lifecycle_msgs/msg/State``: active, asked over ``<node>/get_state``), not a
status text; the planner's ``code = ready`` (``StatusCode.READY``: its planning process is built)
is information for a reader of ``/diagnostics``, nothing waits for it.
"""

from __future__ import annotations

from capture_planner.core.loop import RunStatus
from capture_planner.core.supervisor import HoldReason, Level, Phase, PlanOutcome, StatusCode

__all__ = [
    "CODE", "PHASE", "REASON", "OUTCOME", "CAPTURE_KEYS", "SimCode", "RunStatus", "HoldReason",
    "Level", "Phase", "PlanOutcome", "StatusCode",
]

#: diagnostic value keys
CODE = "code"
PHASE = "phase"
REASON = "reason"
OUTCOME = "outcome"
#: keys of the simulator's capture report (the same names as ``core.loop.RunResult``)
CAPTURE_KEYS = ("miss_distance", "relative_speed", "cos_beta", "capture_time",
                "max_base_attitude_change", "max_reaction_torque")


class SimCode:
    """Codes of the simulator's statuses (``code`` value of ``dynamics_sim``)."""

    STEPPING = "stepping"
    TRACKING = "tracking"
    TRAJECTORY_REJECTED = "trajectory_rejected"
    CAPTURE = "capture"          # the capture report: ``outcome`` says captured or missed
    TIMEOUT = "timeout"          # ``outcome`` = RunStatus.TIMEOUT
    DIVERGED = "diverged"        # ``outcome`` = RunStatus.ERROR
    BAD_SCENARIO = "bad_scenario"
