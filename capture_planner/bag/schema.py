"""rosbag2-compatible ``ros2msg`` schema text and RIHS01 type hashes, from installed .msg files.

Pure Python (no rclpy): the definitions are read from ``<prefix>/share/<pkg>/msg/<Type>.msg``
where the prefixes are ``sys.prefix`` and every entry of ``AMENT_PREFIX_PATH``.

The schema text is what rosbag2's ``LocalMessageDefinitionSource`` produces: the root .msg text,
then for each dependency (sorted, depth first, each type once) a newline, a line of 80 ``=``,
``MSG: pkg/Type`` and that type's .msg text.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

from capture_planner.bag.errors import SchemaError

SEPARATOR = "=" * 80

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
})

# Same expressions as rosbag2_cpp's local_message_definition_source.cpp.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME_RE = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")


def share_dirs() -> list[Path]:
    """Candidate ``share`` directories, in search order: sys.prefix, then AMENT_PREFIX_PATH,
    then the prefix of the running interpreter's base (for a system install)."""
    prefixes = [sys.prefix]
    prefixes += [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.base_prefix)
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


def split_type_name(name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, Type); ``SchemaError`` otherwise."""
    m = _TYPE_NAME_RE.match(name)
    if not m:
        raise SchemaError(f"not a message type name: {name!r} (expected pkg/msg/Type)")
    return m.group(1), m.group(2)


@functools.cache
def _find_file(pkg: str, typ: str, suffix: str) -> Path:
    dirs = share_dirs()
    for d in dirs:
        f = d / pkg / "msg" / f"{typ}{suffix}"
        if f.is_file():
            return f
    raise SchemaError(f"message definition {pkg}/msg/{typ}{suffix} not found under "
                      f"{[str(d) for d in dirs]} (is the package installed? AMENT_PREFIX_PATH?)")


def msg_file(name: str) -> Path:
    """Path of the .msg file of ``name``."""
    return _find_file(*split_type_name(name), ".msg")


@functools.cache
def _msg_text(pkg: str, typ: str) -> str:
    return _find_file(pkg, typ, ".msg").read_text(encoding="utf-8")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Sorted, unique ``pkg/Type`` names of the non-primitive field types in .msg ``text``."""
    deps: set[str] = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        if "/" not in t:
            deps.add(f"{package}/{t}")
        else:
            pkg, typ = split_type_name(t)
            deps.add(f"{pkg}/{typ}")
    return sorted(deps)


@functools.cache
def schema_text(name: str) -> str:
    """The ``ros2msg`` schema text rosbag2 stores for type ``name`` (``pkg/msg/Type``)."""
    pkg, typ = split_type_name(name)
    seen: set[str] = set()

    def append(pkg: str, typ: str) -> str:
        text = _msg_text(pkg, typ)
        result = text
        for dep in msg_dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dtyp = split_type_name(dep)
            result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dpkg, dtyp)
        return result

    return append(pkg, typ)


@functools.cache
def type_hash(name: str) -> str:
    """The ``RIHS01_<sha256>`` type hash of ``name`` from its installed .json type description.

    ``SchemaError`` if the .json file is missing or has no hash for the type.
    """
    pkg, typ = split_type_name(name)
    path = _find_file(pkg, typ, ".json")
    full = f"{pkg}/msg/{typ}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == full:
                return str(entry["hash_string"])
    except (OSError, ValueError, KeyError) as exc:
        raise SchemaError(f"cannot read type hash of {full} from {path}: {exc}") from exc
    raise SchemaError(f"no type hash for {full} in {path}")


def full_type_name(name: str) -> str:
    """Normalise ``pkg/Type`` or ``pkg/msg/Type`` to ``pkg/msg/Type``."""
    pkg, typ = split_type_name(name)
    return f"{pkg}/msg/{typ}"


__all__ = ["SEPARATOR", "share_dirs", "split_type_name", "msg_file", "msg_dependencies",
           "schema_text", "type_hash", "full_type_name"]
