"""live_view: every topic of the capture suite, live, over the Foxglove WebSocket protocol.

A foxglove-sdk WebSocket server (Foxglove's app: "Open connection", ``ws://127.0.0.1:8765``) with
one channel per registry topic: ``ros2msg`` schemas with the full concatenated definitions (the
same text the bag's schema records hold) and ``cdr`` payloads (the wire bytes as received, the
same bytes the bag holds).  Nothing is deserialized for the pass-through.

Two feeds: alone (``ros2 run``), raw subscriptions of its own to every topic; in
``capture-suite --live`` (``--feed stdin``), the recorder's messages framed on standard input
(``viz.live_feed``), so the live view adds no DDS reader the publishers would have to write to,
and it ends when the feed does.

With a scenario (the suite passes it; standalone: the scenario parameters or ``--config``) it also
logs frame transforms on ``/live/frame_transforms`` (the SDK's ``foxglove.FrameTransforms``):
world -> every body of the robot (from the joint states, the base odometry and the model's
kinematics), world -> ``end_effector``, ``target`` and ``grasp_point``, so a viewer can place the
URDF's links (``/robot_description``) and the frames itself.

The server binds 127.0.0.1 unless ``--host`` (or the ``host`` parameter) says otherwise.

Command line (console script ``live_view``)::

    live_view [--host 127.0.0.1] [--port 8765] [--config SCENARIO.yaml] [--ros-args ...]
    live_view --feed stdin [--namespace NS] [--host ...] [--port ...] [--config ...] < frames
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


class LiveServer:
    """The Foxglove server and its channels, fed message by message (no ROS node of its own).

    ``host``/``port``: where the server listens; ``scenario``: a ``core.config.Scenario`` for the
    frame transforms (None: no transforms); ``topics``: resolved topic name -> registry key of
    every channel (its type and durability come from the registry).  :meth:`log` takes a
    message as received (CDR bytes); messages of other topics are ignored.  ``warn`` reports a
    message the frame transforms could not use (throttled by the caller)."""

    def __init__(self, host: str, port: int, scenario: Any = None,
                 topics: dict[str, str] | None = None, warn: Any = None) -> None:
        import foxglove

        self._context = foxglove.Context()
        self.channels: dict[str, Any] = {}
        self.logged: dict[str, int] = {}
        self._warn = warn or (lambda text: print(f"live_view: {text}", file=sys.stderr))
        self._lock = threading.Lock()
        # Latched (transient local) topics: the last message, sent again to each new subscriber
        # (the URDF, the plan, the prediction reach a viewer that connects later).
        self.latched: dict[str, tuple[bytes, int]] = {}
        self._latched_topics: set[str] = set()
        self._frame_topics: dict[str, str] = {}  # resolved name -> registry key
        self._scene_topic: str | None = None
        topics = topics if topics is not None else {t: t for t in TOPICS}
        for name, key in topics.items():
            type_name = full_type_name(TOPICS[key].type_name)
            schema = foxglove.Schema(name=type_name, encoding="ros2msg",
                                     data=schema_text(type_name).encode("utf-8"))
            self.channels[name] = foxglove.Channel(name, message_encoding="cdr", schema=schema,
                                                   context=self._context)
            self.logged[name] = 0
            if TOPICS[key].qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                self._latched_topics.add(name)
            if key in (JOINT_STATES, BASE_ODOM, TARGET_TRUTH):
                self._frame_topics[name] = key
            if key == SCENE:
                self._scene_topic = name
        self._frames = _FrameTracker(scenario, self._context) if scenario is not None else None
        self.server = foxglove.start_server(name="capture_planner", host=host, port=port,
                                            context=self._context,
                                            server_listener=_Listener(self))
        self.host, self.port = host, int(self.server.port)
        self._closed = False

    def log(self, topic: str, data: bytes, log_time: int) -> None:
        """Send one message (CDR bytes, received at ``log_time`` ns) to the viewers."""
        channel = self.channels.get(topic)
        if channel is None:
            return
        if topic in self._latched_topics:
            self.latched[topic] = (data, log_time)
        elif topic == self._scene_topic and _PLAN_NS_BYTES in data:
            self.latched[topic] = (data, log_time)
        channel.log(data, log_time=log_time)
        self.logged[topic] += 1
        key = self._frame_topics.get(topic)
        if key is not None and self._frames is not None:
            try:
                self._frames.on_message(key, data, log_time)
            except Exception as exc:  # a bad message must not stop the pass-through
                self._warn(f"frame transforms from {topic}: {exc}")

    def close(self) -> None:
        """Stop the server (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.server.stop()


class LiveView(Node):
    """Serve the suite's topics over Foxglove WebSocket from subscriptions of its own (see the
    module docstring): the ``live_view`` node of ``ros2 run``.

    ``host``/``port``: where the server listens (parameters ``host``/``port`` when not given);
    ``scenario``: a ``core.config.Scenario`` for the frame transforms (None: no transforms);
    ``topics``: topic names from the registry (default all)."""

    def __init__(self, host: str | None = None, port: int | None = None, scenario: Any = None,
                 topics: list[str] | None = None, **node_kwargs: Any) -> None:
        super().__init__("live_view", **node_kwargs)
        self.declare_parameter("host", DEFAULT_HOST)
        self.declare_parameter("port", DEFAULT_PORT)
        host = str(self.get_parameter("host").value) if host is None else host
        port = int(self.get_parameter("port").value) if port is None else int(port)
        # channels named like the bag's topics: resolved in this node's namespace
        names = {self.resolve_topic_name(TOPICS[t].name): t for t in topics or list(TOPICS)}
        self.live = LiveServer(host, port, scenario, names,
                               warn=lambda text: self.get_logger().warning(
                                   text, throttle_duration_sec=5.0))
        for name, key in names.items():
            spec = TOPICS[key]
            self.create_subscription(spec.msg_type, name, self._make_callback(name),
                                     _live_qos(spec.qos), raw=True,
                                     # no QoS event handlers: each is a waitable the executor
                                     # rebuilds into its wait set on every message
                                     event_callbacks=SubscriptionEventCallbacks(
                                         use_default_callbacks=False))
        self.host, self.port = self.live.host, self.live.port
        self.get_logger().info(f"live view: ws://{self.host}:{self.port} ({len(self.live.channels)} "
                               "topics, Foxglove: Open connection)")

    def _make_callback(self, topic: str) -> Any:
        log = self.live.log

        def callback(data: bytes, info: Any) -> None:
            log(topic, bytes(data), int(info.get("received_timestamp") or time.time_ns()))

        return callback

    def close(self) -> None:
        """Stop the server (idempotent)."""
        self.live.close()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _listener_base() -> type:
    import foxglove

    return foxglove.ServerListener


class _Listener(_listener_base()):  # type: ignore[misc]
    """Server events: a client subscribing to a latched topic gets its last message again."""

    def __init__(self, view: LiveServer) -> None:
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


def resolved_topics(namespace: str = "") -> dict[str, str]:
    """Every registry topic's resolved name in ``namespace`` -> its registry key (``/clock``
    stays global), as the recorder names them in the bag."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return {(spec.name if spec.name.startswith("/") else f"{ns}/{spec.name}"): key
            for key, spec in TOPICS.items()}


def serve_feed(stream: Any, host: str, port: int, scenario: Any = None,
               namespace: str = "") -> LiveServer:
    """``--feed stdin``: serve the messages framed on ``stream`` (``viz.live_feed``: the
    recorder's pipe in ``capture-suite --live``) until its end of file; no DDS at all.
    Returns the (closed) server."""
    from capture_planner.viz.live_feed import read_frames

    last_warning = [0.0]

    def warn(text: str) -> None:  # at most one every 5 s, like the node's throttled logger
        if time.monotonic() - last_warning[0] >= 5.0:
            last_warning[0] = time.monotonic()
            print(f"live_view: {text}", file=sys.stderr, flush=True)

    live = LiveServer(host, port, scenario, resolved_topics(namespace), warn=warn)
    print(f"live_view: ws://{live.host}:{live.port} ({len(live.channels)} topics from the "
          "recorder, Foxglove: Open connection)", file=sys.stderr, flush=True)
    try:
        for topic, data, log_time in read_frames(stream):
            live.log(topic, data, log_time)
    finally:
        live.close()
    return live


def main(argv: list[str] | None = None) -> int:
    """Console script ``live_view``."""
    argv = list(sys.argv if argv is None else argv)
    args_wo_ros = rclpy.utilities.remove_ros_args(argv)[1:]
    p = argparse.ArgumentParser(prog="live_view", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default=None, help=f"address to listen on (default {DEFAULT_HOST}; "
                   "the 'host' parameter)")
    p.add_argument("--port", type=int, default=None, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--config", type=Path, default=None,
                   help="scenario file: adds the frame transforms of the robot and the target")
    p.add_argument("--feed", choices=["dds", "stdin"], default="dds",
                   help="where messages come from: subscriptions of its own (dds, default), or "
                   "the recorder's frames on standard input (stdin: capture-suite --live)")
    p.add_argument("--namespace", default="",
                   help="--feed stdin: the suite's namespace (the channels' topic names)")
    args = p.parse_args(args_wo_ros)
    scenario = None
    try:
        if args.config is not None:
            from capture_planner.core.config import load_scenario

            scenario = load_scenario(args.config)
        if args.feed == "stdin":
            serve_feed(sys.stdin.buffer, args.host or DEFAULT_HOST,
                       DEFAULT_PORT if args.port is None else args.port, scenario, args.namespace)
            return 0
    except KeyboardInterrupt:
        return 0
    except Exception as exc:
        print(f"live_view: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    node = None
    try:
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

__all__ = ["LiveView", "LiveServer", "serve_feed", "resolved_topics", "main", "DEFAULT_HOST",
           "DEFAULT_PORT", "FRAME_TRANSFORMS_TOPIC"]
