"""Replay a bag: republish its topics with the original timing scaled by a rate factor.

The stored CDR bytes are published unchanged (rclpy's ``Publisher.publish`` accepts ``bytes``
and publishes them raw).  Publishers use the QoS offered when the bag was recorded (channel
metadata ``offered_qos_profiles``), else the registry profile.  /clock follows the bag's
timeline: a recorded /clock is republished as is; otherwise (unless ``--no-clock``) a
rosgraph_msgs/Clock with the bag's log time is synthesized every ``clock_period_s``.

Command line (console script ``capture-replay``)::

    capture-replay BAG [--rate R] [--topics T ...] [--no-clock] [--loop]
                   [--wait-for-subscribers S]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile

from capture_msgs_py.convert import time_from_ns
from capture_msgs_py.qos import CLOCK_QOS, qos_from_dict
from capture_msgs_py.topics import CLOCK, message_class, topic_spec
from capture_planner.bag import BagReader

#: Minimum publisher depth used for replay (reliable topics at 1 kHz).
MIN_REPLAY_DEPTH = 100


def replay_qos(topic: str, offered: list[dict[str, Any]]) -> QoSProfile:
    """Publisher QoS for replaying ``topic``: the recorded offered profile (first one), else the
    registry profile, else rmw default; keep-last depth at least ``MIN_REPLAY_DEPTH``, except
    for transient-local (latched) topics, which keep the registry depth (else 1)."""
    spec = topic_spec(topic)  # any namespace's name of a registry topic
    if offered:
        q = qos_from_dict(offered[0])
    elif spec is not None:
        q = spec.qos
    else:
        q = QoSProfile(depth=10)
    if q.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        depth = spec.qos.depth if spec is not None else 1
    else:
        depth = max(q.depth, MIN_REPLAY_DEPTH)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=q.reliability,
                      durability=q.durability)


class Player:
    """Republish a bag into a ROS context.

    Parameters
    ----------
    bag_path:
        The .mcap file.
    context:
        rclpy Context for the player's node (default: the global context); ignored if ``node``
        is given.
    node:
        Use this node for the publishers instead of creating one.
    rate:
        Playback speed factor (2.0 = twice as fast); must be > 0.
    topics:
        Only these topics (default: all in the bag).
    publish_clock:
        Publish /clock: the recorded one if the bag has it, else synthesized from log times.
    clock_period_s:
        Wall-clock period of the synthesized /clock (s).
    loop:
        Start again at the end (until :meth:`stop`).
    recover:
        Open a truncated bag in recovery mode.
    """

    def __init__(self, bag_path: str | Path, *, context: Context | None = None,
                 node: Node | None = None, rate: float = 1.0,
                 topics: Iterable[str] | None = None, publish_clock: bool = True,
                 clock_period_s: float = 0.01, loop: bool = False, recover: bool = False) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.reader = BagReader(bag_path, recover=recover)
        self.rate = float(rate)
        self.loop = loop
        self.clock_period_ns = max(1, int(clock_period_s * 1e9))
        bag_topics = self.reader.topics
        wanted = list(bag_topics) if topics is None else list(topics)
        missing = [t for t in wanted if t not in bag_topics]
        if missing:
            raise ValueError(f"topics not in bag {bag_path}: {missing}")
        if not publish_clock:
            wanted = [t for t in wanted if t != CLOCK]
        self.topics = wanted
        self.synthesize_clock = publish_clock and CLOCK not in wanted
        self._own_node = node is None
        self.node = node or Node("capture_replay", context=context)
        self.publishers: dict[str, Any] = {}
        for t in wanted:
            info = bag_topics[t]
            self.publishers[t] = self.node.create_publisher(
                message_class(info.type), t, replay_qos(t, info.offered_qos_profiles))
        self.clock_publisher = None
        if self.synthesize_clock:
            self.clock_publisher = self.node.create_publisher(
                message_class("rosgraph_msgs/msg/Clock"), CLOCK, CLOCK_QOS)
        self._stop = threading.Event()
        self.counts: dict[str, int] = dict.fromkeys(wanted, 0)
        self.clock_count = 0

    def wait_for_subscribers(self, timeout_s: float = 10.0, topics: Iterable[str] | None = None,
                             min_count: int = 1) -> bool:
        """Wait (bounded) until every topic (default: all replayed) has ``min_count``
        subscribers; returns whether they all did."""
        pubs = [self.publishers[t] for t in (topics if topics is not None else self.topics)]
        deadline = time.monotonic() + timeout_s
        while True:
            if all(p.get_subscription_count() >= min_count for p in pubs):
                return True
            if time.monotonic() >= deadline or self._stop.is_set():
                return False
            self._stop.wait(0.02)

    def stop(self) -> None:
        """Ask :meth:`play` to return (thread-safe)."""
        self._stop.set()

    def _publish_clock(self, bag_ns: int) -> None:
        msg = message_class("rosgraph_msgs/msg/Clock")()
        msg.clock = time_from_ns(max(0, bag_ns))
        self.clock_publisher.publish(msg)
        self.clock_count += 1

    def _play_once(self) -> bool:
        """One pass over the bag; False if stopped."""
        t0 = time.monotonic_ns()
        first: int | None = None
        next_clock_ns: int | None = None
        for m in self.reader.messages(topics=self.topics):
            if first is None:
                first = m.log_time_ns
                next_clock_ns = first
            target = t0 + (m.log_time_ns - first) / self.rate
            while True:
                if self._stop.is_set():
                    return False
                now = time.monotonic_ns()
                bag_now = first + (now - t0) * self.rate
                if self.synthesize_clock and next_clock_ns is not None and \
                        next_clock_ns <= min(bag_now, m.log_time_ns):
                    self._publish_clock(int(next_clock_ns))
                    next_clock_ns += self.clock_period_ns * self.rate
                    continue
                if now >= target:
                    break
                wake = target
                if self.synthesize_clock and next_clock_ns is not None:
                    wake = min(wake, t0 + (next_clock_ns - first) / self.rate)
                self._stop.wait(max(0.0, (wake - now) / 1e9))
            self.publishers[m.topic].publish(bytes(m.data))
            self.counts[m.topic] += 1
        return True

    def play(self) -> dict[str, int]:
        """Replay the bag (blocking; repeats if ``loop``); returns messages published per topic."""
        while self._play_once() and self.loop and not self._stop.is_set():
            pass
        return dict(self.counts)

    def close(self) -> None:
        """Destroy the publishers (and the node if the player created it)."""
        for p in self.publishers.values():
            self.node.destroy_publisher(p)
        if self.clock_publisher is not None:
            self.node.destroy_publisher(self.clock_publisher)
        self.publishers.clear()
        if self._own_node:
            self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Console script ``capture-replay``."""
    argv = list(sys.argv if argv is None else argv)
    rclpy.init(args=argv)
    args_wo_ros = rclpy.utilities.remove_ros_args(argv)[1:]
    p = argparse.ArgumentParser(prog="capture-replay", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="the .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (> 0)")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    p.add_argument("--loop", action="store_true", help="repeat until interrupted")
    p.add_argument("--recover", action="store_true", help="read a truncated bag")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber on every topic before starting")
    args = p.parse_args(args_wo_ros)
    player = None
    try:
        player = Player(args.bag, rate=args.rate, topics=args.topics,
                        publish_clock=not args.no_clock, loop=args.loop, recover=args.recover)
        if args.wait_for_subscribers > 0:
            player.wait_for_subscribers(args.wait_for_subscribers)
        counts = player.play()
        print(f"capture-replay: published {sum(counts.values())} messages", file=sys.stderr)
        for topic, n in counts.items():
            print(f"  {topic}: {n}", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        print(f"capture-replay: {exc}", file=sys.stderr)
        return 2
    finally:
        if player is not None:
            try:
                player.close()
            except Exception:
                pass
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["Player", "main", "replay_qos", "MIN_REPLAY_DEPTH"]
