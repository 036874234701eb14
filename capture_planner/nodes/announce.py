"""What a node says in its log: one INFO line at start-up (what it waits for) and one line on
every change of state (level or kind of its /diagnostics status), at the status's severity.
Kept here so every node words it the same way; ``DiagnosticsPublisher`` calls it."""

from __future__ import annotations

from rclpy.node import Node

from capture_msgs_py import diagnostics

#: Topics every node has that say nothing about what it waits for.
_INFRASTRUCTURE = ("/parameter_events", "/clock")


def startup_line(node: Node) -> str:
    """``started in /ns; waiting for /a, /b (sim time from /clock)``."""
    topics = sorted({s.topic_name for s in node.subscriptions
                     if s.topic_name not in _INFRASTRUCTURE})
    sim = node.get_parameter("use_sim_time").value if node.has_parameter("use_sim_time") else False
    waits = ", ".join(topics) if topics else "nothing (it publishes only)"
    clock = " (sim time from /clock)" if sim else ""
    return f"started in namespace {node.get_namespace()}; waiting for {waits}{clock}"


def state_of(level: int, message: str) -> tuple[int, str]:
    """The state a status expresses: its level and the kind of message (the text before any
    ':' detail), so changing numbers in a message are not a new state."""
    return int(level), message.split(":")[0].strip()


def log_state(node: Node, level: int, message: str) -> None:
    """Log a new state at its severity: OK -> INFO, WARN -> WARN, ERROR/STALE -> ERROR."""
    logger = node.get_logger()
    text = f"state: {message}"
    if level == diagnostics.OK:
        logger.info(text)
    elif level == diagnostics.WARN:
        logger.warning(text)
    else:
        logger.error(text)


__all__ = ["log_state", "startup_line", "state_of"]
