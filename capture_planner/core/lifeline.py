"""No orphans: a child process ends when its parent does, even when the parent is SIGKILLed.

``die_with_parent()`` is called first thing in every child the suite starts (node processes,
the planning process, sample workers): Linux's parent-death signal (``prctl(PR_SET_PDEATHSIG)``
through ctypes; the kernel delivers it when the parent dies, however it dies), and a watchdog
thread that notices being re-parented (``os.getppid()`` changes) for the rare cases the signal
cannot cover (another OS, a parent that died before the call).  multiprocessing's resource
tracker needs neither: it exits when the last process holding its pipe has gone.

Caveat of ``PR_SET_PDEATHSIG``: "parent" is the *thread* that forked the child; start children
from long-lived threads (the planner node does, from its planning thread).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1
WATCHDOG_PERIOD_S = 0.5
"""How often the watchdog thread checks the parent pid [s, wall]."""


def _set_pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int | None = None, sig: int = signal.SIGKILL) -> None:
    """End this process when its parent ends (``parent_pid``: the expected parent; default the
    current one).  Exits at once if the parent is already gone."""
    expected = os.getppid() if parent_pid is None else parent_pid
    _set_pdeathsig(sig)
    if os.getppid() != expected:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            threading.Event().wait(WATCHDOG_PERIOD_S)
            if os.getppid() != expected:
                os._exit(1)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()


def preexec_die_with_parent() -> None:
    """``subprocess.Popen(preexec_fn=...)``: the parent-death signal only (no thread between fork
    and exec); survives the exec of the child program."""
    _set_pdeathsig(signal.SIGKILL)


__all__ = ["die_with_parent", "preexec_die_with_parent"]
