"""DDS stays on this machine: the Fast DDS profile shipped with the package and the environment
that puts it in effect.

``config/fastdds_localhost.xml`` (installed to ``share/capture_planner/config``) gives every
participant shared memory plus UDPv4 restricted to 127.0.0.1 (interface allow-list), no built-in
transports, discovery by unicast to 127.0.0.1 only (no multicast).  Fast DDS 2.x (Jazzy) reads
the file named by ``FASTRTPS_DEFAULT_PROFILES_FILE``, Fast DDS 3 by
``FASTDDS_DEFAULT_PROFILES_FILE``: both are set.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone is not enough: with it rmw_fastrtps (8.4)
*adds* a UDPv4 transport of its own without an interface allow-list, whose sockets bind to
0.0.0.0 and to the machine's outside address.  With the profile in effect the range is therefore
``SYSTEM_DEFAULT`` ("use the middleware's configuration": the profile, which confines discovery to
127.0.0.1); such participants still discover LOCALHOST-range ones on the same machine.

No ROS import: the environment must be set before the first DDS participant of the process.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

PROFILE_NAME = "fastdds_localhost.xml"
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def localhost_profile() -> Path:
    """The shipped profile: in the source tree, else in the installed share folder."""
    here = Path(__file__).resolve().parents[1] / "config" / PROFILE_NAME
    if here.is_file():
        return here
    try:  # installed with colcon: share/capture_planner/config
        from ament_index_python.packages import get_package_share_directory  # type: ignore

        share = Path(get_package_share_directory("capture_planner")) / "config" / PROFILE_NAME
        if share.is_file():
            return share
    except Exception:
        pass
    raise FileNotFoundError(f"Fast DDS profile {PROFILE_NAME} not found (looked in {here.parent})")


def configure_dds_environment(environ: MutableMapping[str, str] | None = None) -> Path | None:
    """Put the loopback profile in effect unless a profile is already chosen (a robot network
    sets its own): set both profile variables and the discovery range ``SYSTEM_DEFAULT``.
    Returns the profile in effect when it is ours, else None (the caller's choice is kept)."""
    env = os.environ if environ is None else environ
    chosen = [env[v] for v in PROFILE_VARS if env.get(v)]
    ours = localhost_profile()
    if chosen and any(Path(c).resolve() != ours for c in chosen):
        return None
    for var in PROFILE_VARS:
        env[var] = str(ours)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return ours


__all__ = ["PROFILE_VARS", "configure_dds_environment", "localhost_profile"]
