"""The command-line vocabulary every tool shares (one place, so the tools agree).

* ``--config FILE``: a scenario parameter file; the default is the package's
  ``config/paper_table1.yaml`` (the source tree's, else the installed share folder's), never a
  path relative to the working directory.
* ``--output PATH``: what a tool writes (a bag, a folder of figures); older spellings stay as
  hidden, deprecated aliases.
* ``BAG``: a positional argument where a bag is the input.
* ``--ros-args ...``: passed through to the nodes (``split_ros_args``); a ``-r __ns:=/NS`` remap
  among them is the suite's namespace (``namespace_of``).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

PACKAGE = "capture_planner"
DEFAULT_SCENARIO = "paper_table1.yaml"


def share_config_dirs() -> list[Path]:
    """Where the package's scenario files are: the source tree, then the installed share folder
    (ament index, else the install prefix of this interpreter)."""
    dirs = [Path(__file__).resolve().parents[1] / "config"]
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except Exception:  # not installed with colcon, or no ament index on this machine
        pass
    dirs.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    return dirs


def default_config(name: str = DEFAULT_SCENARIO) -> Path:
    """The package's scenario file ``name`` (FileNotFoundError listing where it looked)."""
    dirs = share_config_dirs()
    for d in dirs:
        if (d / name).is_file():
            return (d / name).resolve()
    raise FileNotFoundError(f"scenario {name} not found in {', '.join(map(str, dirs))}")


def add_config(p: argparse.ArgumentParser, required: bool = False) -> None:
    """``--config FILE`` (default: the package's paper scenario unless ``required``)."""
    p.add_argument("--config", type=Path, required=required, default=None,
                   help="scenario parameter file" + ("" if required else
                                                      f" (default: the package's {DEFAULT_SCENARIO})"))


def add_output(p: argparse.ArgumentParser, help_text: str, *deprecated: str,
               default: str | None = None) -> None:
    """``--output PATH`` plus hidden deprecated aliases (e.g. ``--bag``, ``--out``)."""
    p.add_argument("--output", dest="output", default=default, help=help_text)
    for alias in deprecated:
        p.add_argument(alias, dest="output", help=argparse.SUPPRESS)


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(tool arguments, ``--ros-args ...`` section(s) for the nodes, ``--ros-args`` included)."""
    if "--ros-args" not in argv:
        return list(argv), []
    i = argv.index("--ros-args")
    own, ros = list(argv[:i]), list(argv[i:])
    if "--" in ros:  # --ros-args ... -- more tool arguments
        j = ros.index("--")
        own += ros[j + 1:]
        ros = ros[:j]
    return own, ros


_NS_REMAP = re.compile(r"^(?:[\w/]*:)?__ns:=(.*)$")


def namespace_of(ros_args: list[str] | None, namespace: str = "") -> str:
    """The suite's namespace, ``/NS`` or "": ``namespace`` or the last ``__ns:=`` remap."""
    ns = namespace
    args = list(ros_args or [])
    for i, a in enumerate(args):
        if a in ("-r", "--remap") and i + 1 < len(args) and (m := _NS_REMAP.match(args[i + 1])):
            ns = m.group(1)
    ns = ns.strip().strip("/")
    return f"/{ns}" if ns else ""


__all__ = ["add_config", "add_output", "default_config", "namespace_of", "share_config_dirs",
           "split_ros_args"]
