"""The capture suite: entry script, replay, report."""
