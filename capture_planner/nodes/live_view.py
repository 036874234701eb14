"""live_view: every topic of the capture suite, live, over the Foxglove WebSocket protocol.

A foxglove-sdk WebSocket server (Foxglove's app: "Open connection", ``ws://127.0.0.1:8765``) with
one channel per registry topic: ``ros2msg`` schemas with the full concatenated definitions (the
same text the bag's schema records hold) and ``cdr`` payloads (the wire bytes as received, the
same bytes the bag holds).  Raw subscriptions: nothing is deserialized for the pass-through.

With a scenario (the suite passes it; standalone: the scenario parameters or ``--config``) it also
logs frame transforms on ``/live/frame_transforms`` (the SDK's ``foxglove.FrameTransforms``):
world -> every body of the robot (from the joint states, the base odometry and the model's
kinematics), world -> ``end_effector``, ``target`` and ``grasp_point``, so a viewer can place the
URDF's links (``/robot_description``) and the frames itself.

The server binds 127.0.0.1 unless ``--host`` (or the ``host`` parameter) says otherwise.

Command line (console script ``live_view``)::

    live_view [--host 127.0.0.1] [--port 8765] [--config SCENARIO.yaml] [--ros-args ...]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile

from capture_msgs_py.frames import GRASP_POINT, TARGET, WORLD
from capture_msgs_py.topics import BASE_ODOM, JOINT_STATES, SCENE, TARGET_TRUTH, TOPICS
from capture_planner.bag.schema import full_type_name, schema_text
from capture_planner.viz.scene import PLAN_PREFIX

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
FRAME_TRANSFORMS_TOPIC = "/live/frame_transforms"
#: Frame transforms are sent at most this often [Hz, wall clock]: enough for a viewer, and they
#: cost a deserialization and forward kinematics each.
FRAME_RATE_HZ = 10.0
#: The planner's scene markers (namespaces ``plan/...``, ``viz.scene.PLAN_NAMESPACES``) are drawn
#: once per plan: the live view keeps the last such message like a latched one.  Their namespace
#: strings are in the CDR bytes; looking for the prefix avoids deserializing every scene message.
_PLAN_NS_BYTES = PLAN_PREFIX.encode()


def _live_qos(profile: QoSProfile) -> QoSProfile:
    """The publishers' reliability and durability (so a latched sample arrives), shallow queue."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(10, min(int(profile.depth), 100)),
                      reliability=profile.reliability, durability=profile.durability)


class LiveView(Node):
    """Serve the suite's topics over Foxglove WebSocket (see module docstring).

    ``host``/``port``: where the server listens (parameters ``host``/``port`` when not given);
    ``scenario``: a ``core.config.Scenario`` for the frame transforms (None: no transforms);
    ``topics``: topic names from the registry (default all)."""

    def __init__(self, host: str | None = None, port: int | None = None, scenario: Any = None,
                 topics: list[str] | None = None, **node_kwargs: Any) -> None:
        super().__init__("live_view", **node_kwargs)
        import foxglove

        self.declare_parameter("host", DEFAULT_HOST)
        self.declare_parameter("port", DEFAULT_PORT)
        host = str(self.get_parameter("host").value) if host is None else host
        port = int(self.get_parameter("port").value) if port is None else int(port)
        self._fg = foxglove
        self._context = foxglove.Context()
        self.channels: dict[str, Any] = {}
        self.logged: dict[str, int] = {}
        self._lock = threading.Lock()
        # Latched (transient local) topics: the last message, sent again to each new subscriber
        # (the URDF, the plan, the prediction reach a viewer that connects later).
        self.latched: dict[str, tuple[bytes, int]] = {}
        self._latched_topics = {t for t, spec in TOPICS.items()
                                if spec.qos.durability == DurabilityPolicy.TRANSIENT_LOCAL}
        for topic in topics or list(TOPICS):
            spec = TOPICS[topic]
            type_name = full_type_name(spec.type_name)
            schema = foxglove.Schema(name=type_name, encoding="ros2msg",
                                     data=schema_text(type_name).encode("utf-8"))
            self.channels[topic] = foxglove.Channel(topic, message_encoding="cdr", schema=schema,
                                                    context=self._context)
            self.logged[topic] = 0
            self.create_subscription(spec.msg_type, topic, self._make_callback(topic),
                                     _live_qos(spec.qos), raw=True,
                                     # no QoS event handlers: each is a waitable the executor
                                     # rebuilds into its wait set on every message
                                     event_callbacks=SubscriptionEventCallbacks(
                                         use_default_callbacks=False))
        self._frames = _FrameTracker(scenario, self._context) if scenario is not None else None
        self.server = foxglove.start_server(name="capture_planner", host=host, port=port,
                                            context=self._context,
                                            server_listener=_Listener(self))
        self.host, self.port = host, int(self.server.port)
        self.get_logger().info(f"live view: ws://{self.host}:{self.port} ({len(self.channels)} "
                               "topics, Foxglove: Open connection)")
        self._closed = False

    def _make_callback(self, topic: str) -> Any:
        channel = self.channels[topic]
        frames_topic = topic in (JOINT_STATES, BASE_ODOM, TARGET_TRUTH)
        latched = topic in self._latched_topics
        scene = topic == SCENE

        def callback(data: bytes, info: Any) -> None:
            log_time = int(info.get("received_timestamp") or time.time_ns())
            data = bytes(data)
            if latched:
                self.latched[topic] = (data, log_time)
            elif scene and _PLAN_NS_BYTES in data:
                self.latched[topic] = (data, log_time)
            channel.log(data, log_time=log_time)
            self.logged[topic] += 1
            if frames_topic and self._frames is not None:
                try:
                    self._frames.on_message(topic, data, log_time)
                except Exception as exc:  # a bad message must not stop the pass-through
                    self.get_logger().warning(f"frame transforms from {topic}: {exc}",
                                              throttle_duration_sec=5.0)

        return callback

    def close(self) -> None:
        """Stop the server (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.server.stop()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _listener_base() -> type:
    import foxglove

    return foxglove.ServerListener


class _Listener(_listener_base()):  # type: ignore[misc]
    """Server events: a client subscribing to a latched topic gets its last message again."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        last = self.view.latched.get(channel.topic)
        if last is None:
            return
        # After the subscription is in place (the callback runs while the server adds it).
        threading.Timer(0.05, self.view.channels[channel.topic].log, args=(last[0],),
                        kwargs={"log_time": last[1]}).start()


class _FrameTracker:
    """World -> body frames from the latest joint state and base odometry (the model's forward
    kinematics), world -> target and grasp point from the target truth."""

    def __init__(self, scenario: Any, context: Any) -> None:
        from foxglove.channels import FrameTransformsChannel

        from capture_planner.core.dynamics import dynamics_from_scenario
        from capture_planner.core.target import TargetProperties
        from capture_planner.viz.scene import RobotKinematics

        dyn = dynamics_from_scenario(scenario)
        self.kin = RobotKinematics(dyn)
        self.model = dyn.model
        self.grasp_point = TargetProperties.from_scenario(scenario).grasp_point
        self.channel = FrameTransformsChannel(FRAME_TRANSFORMS_TOPIC, context=context)
        self._joint_data: bytes | None = None
        self._next: dict[str, float] = {}

    def on_message(self, topic: str, data: bytes, log_time: int) -> None:
        """Joint states are kept as bytes; a base odometry with the same stamp (published right
        after them) gives the robot's frames; the target truth gives target and grasp point.
        At most ``FRAME_RATE_HZ`` each."""
        from rclpy.serialization import deserialize_message

        from capture_msgs_py import joint_state_from_msg, odometry_from_msg, quaternion_to_yaw
        from capture_planner.core.target import quat_to_rot, rot_to_quat

        if topic == JOINT_STATES:
            self._joint_data = data
            return
        now = time.monotonic()
        if now < self._next.get(topic, 0.0):
            return
        msg = deserialize_message(data, TOPICS[topic].msg_type)
        stamp = msg.header.stamp
        od = odometry_from_msg(msg)
        q = np.asarray(od.quaternion, float)
        if topic == TARGET_TRUTH:
            self._next[topic] = now + 1.0 / FRAME_RATE_HZ
            grasp = np.asarray(od.position) + quat_to_rot(q) @ self.grasp_point
            self.channel.log(self._transforms(stamp, [(TARGET, od.position, q),
                                                      (GRASP_POINT, grasp, q)]), log_time=log_time)
            return
        if self._joint_data is None:
            return
        js_msg = deserialize_message(self._joint_data, TOPICS[JOINT_STATES].msg_type)
        if (js_msg.header.stamp.sec, js_msg.header.stamp.nanosec) != (stamp.sec, stamp.nanosec):
            return  # not the same instant: try the next odometry
        js = joint_state_from_msg(js_msg)
        if js.positions is None or len(js.positions) != self.model.n_joints:
            return
        self._next[topic] = now + 1.0 / FRAME_RATE_HZ
        base_pose = np.r_[od.position[:2], quaternion_to_yaw(q)] if self.model.planar \
            else np.r_[od.position, q]
        qv = self.kin.configuration(base_pose, js.positions)
        origins, rot = self.kin.bodies(qv)
        R_e, r_e = self.kin.end_effector(qv)
        frames = [(b.name, origins[i], rot_to_quat(rot[i])) for i, b in enumerate(self.model.bodies)]
        frames.append((self.model.ee_name, r_e, rot_to_quat(R_e)))
        self.channel.log(self._transforms(stamp, frames), log_time=log_time)

    def _transforms(self, stamp: Any, frames: list[tuple[str, Any, Any]]) -> Any:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

        ts = Timestamp(sec=int(stamp.sec), nsec=int(stamp.nanosec))
        return FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=name,
                           translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                           rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                               w=float(q[3])))
            for name, p, q in frames])


def main(argv: list[str] | None = None) -> int:
    """Console script ``live_view``."""
    argv = list(sys.argv if argv is None else argv)
    rclpy.init(args=argv)
    args_wo_ros = rclpy.utilities.remove_ros_args(argv)[1:]
    p = argparse.ArgumentParser(prog="live_view", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default=None, help=f"address to listen on (default {DEFAULT_HOST}; "
                   "the 'host' parameter)")
    p.add_argument("--port", type=int, default=None, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario file: adds the frame transforms of the robot and the target")
    args = p.parse_args(args_wo_ros)
    node = None
    try:
        scenario = None
        if args.config is not None:
            from capture_planner.core.config import load_scenario

            scenario = load_scenario(args.config)
        node = LiveView(host=args.host, port=args.port, scenario=scenario)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        print(f"live_view: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["LiveView", "main", "DEFAULT_HOST", "DEFAULT_PORT", "FRAME_TRANSFORMS_TOPIC"]
