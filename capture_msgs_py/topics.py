"""Topic registry of the capture suite: topic name -> message type and QoS (the contract).

>>> TOPICS[TARGET_STATE].msg_type is Odometry
True
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from capture_msgs_py.qos import CLOCK_QOS, DIAGNOSTICS_QOS, LATCHED_QOS, SENSOR_QOS, STATE_QOS

TARGET_MEASUREMENT = "/target/measurement"
TARGET_STATE = "/target/state"
CAPTURE_PREDICTION = "/capture/prediction"
PLANNER_TRAJECTORY = "/planner/trajectory"
JOINT_STATES = "/joint_states"
BASE_ODOM = "/base/odom"
END_EFFECTOR_POSE = "/end_effector/pose"
BASE_REACTION_WRENCH = "/base/reaction_wrench"
TARGET_TRUTH = "/target/truth"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
SCENE = "/visualization/scene"
ROBOT_DESCRIPTION = "/robot_description"


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the suite: name, message class, QoS profile and a one-line description."""

    name: str
    msg_type: Any
    qos: QoSProfile
    description: str

    @property
    def type_name(self) -> str:
        """ROS type name, ``pkg/msg/Type``."""
        return type_name(self.msg_type)


TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(TARGET_MEASUREMENT, PoseWithCovarianceStamped, SENSOR_QOS,
                  "noisy target pose measurement in world (m, rad; covariance m^2, rad^2)"),
        TopicSpec(TARGET_STATE, Odometry, STATE_QOS,
                  "estimated target state: pose in world, twist in target frame (m/s, rad/s)"),
        TopicSpec(CAPTURE_PREDICTION, Odometry, LATCHED_QOS,
                  "predicted target state at the optimal capture time (stamp = capture time)"),
        TopicSpec(PLANNER_TRAJECTORY, JointTrajectory, LATCHED_QOS,
                  "planned joint trajectory; header.stamp is its start time"),
        TopicSpec(JOINT_STATES, JointState, STATE_QOS,
                  "manipulator joint positions (rad), velocities (rad/s), efforts (N m)"),
        TopicSpec(BASE_ODOM, Odometry, STATE_QOS,
                  "base pose in world, twist in base_link"),
        TopicSpec(END_EFFECTOR_POSE, PoseStamped, STATE_QOS, "end-effector pose in world"),
        TopicSpec(BASE_REACTION_WRENCH, WrenchStamped, STATE_QOS,
                  "reaction wrench on the base in base_link (N, N m)"),
        TopicSpec(TARGET_TRUTH, Odometry, STATE_QOS,
                  "simulated ground truth of the target: pose in world, twist in target"),
        TopicSpec(CLOCK, Clock, CLOCK_QOS, "simulation time"),
        TopicSpec(DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_QOS, "node diagnostics"),
        TopicSpec(SCENE, MarkerArray, STATE_QOS,
                  "3-D scene in world: robot, target, grasp point, tip trail (simulator, namespaces "
                  "truth/*) and predicted capture pose, planned tip path (planner, plan/*)"),
        TopicSpec(ROBOT_DESCRIPTION, String, LATCHED_QOS,
                  "the simulated robot's URDF (transient local, the ROS convention)"),
    )
}


def type_name(msg_type: Any) -> str:
    """Return ``pkg/msg/Type`` for a message class or instance."""
    cls = msg_type if isinstance(msg_type, type) else type(msg_type)
    module = cls.__module__.split(".")
    return f"{module[0]}/{module[1]}/{cls.__name__}"


def message_class(name: str) -> Any:
    """Import the message class for ``pkg/msg/Type`` (or ``pkg/Type``); ``ValueError`` if unknown."""
    parts = name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"not a ROS type name: {name!r} (expected pkg/msg/Type)")
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"unknown message type {name!r}: {exc}") from exc


def topic_type(topic: str) -> Any:
    """Message class of a registry topic; ``KeyError`` naming the topic if it is not registered."""
    try:
        return TOPICS[topic].msg_type
    except KeyError:
        raise KeyError(f"topic {topic!r} is not in the capture topic registry") from None


def topic_qos(topic: str) -> QoSProfile:
    """QoS profile of a registry topic."""
    try:
        return TOPICS[topic].qos
    except KeyError:
        raise KeyError(f"topic {topic!r} is not in the capture topic registry") from None


__all__ = [
    "TARGET_MEASUREMENT", "TARGET_STATE", "CAPTURE_PREDICTION", "PLANNER_TRAJECTORY",
    "JOINT_STATES", "BASE_ODOM", "END_EFFECTOR_POSE", "BASE_REACTION_WRENCH", "TARGET_TRUTH",
    "CLOCK", "DIAGNOSTICS", "SCENE", "ROBOT_DESCRIPTION", "TopicSpec", "TOPICS", "type_name",
    "message_class", "topic_type", "topic_qos",
]
