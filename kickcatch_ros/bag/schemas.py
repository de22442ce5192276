"""Message definitions and type hashes for bags, from the installed interfaces (no rclpy).

rosbag2 embeds every topic's *complete* message definition in the MCAP
schema (encoding ``ros2msg``): the type's own ``.msg`` text first, then each
dependency preceded by a line of 80 ``=`` and ``MSG: pkg/msg/Type``
(rosbag2 docs/message_definition_encoding.md). We build it from the
``.msg`` files the ROS prefix installs (``<prefix>/share/<pkg>/msg/``),
custom ``kickcatch_interfaces`` included, and take the RIHS01 type hash from
the ``.json`` type description rosidl installs beside them, falling back to
rosbags' own hash computation (they agree; tests check it).
"""
from __future__ import annotations

import json
import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

DELIMITER = "=" * 80
SCHEMA_ENCODING = "ros2msg"


class SchemaError(LookupError):
    """A message type has no installed definition."""


def prefixes() -> list[Path]:
    """ROS prefixes to search: AMENT_PREFIX_PATH, then this interpreter's prefix."""
    out = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if Path(sys.prefix) not in out:
        out.append(Path(sys.prefix))
    return out


def normalize(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3:
        return type_name
    raise SchemaError(f"not a ROS message type name: {type_name!r}")


def _interface_file(type_name: str, suffix: str) -> Path | None:
    pkg, kind, name = normalize(type_name).split("/")
    for pfx in prefixes():
        f = pfx / "share" / pkg / kind / f"{name}{suffix}"
        if f.is_file():
            return f
    return None


def _field_types(fields) -> list[str]:
    """Names of the message types the parsed fields refer to."""
    out = []
    for _, (node, arg) in fields:
        if node == Nodetype.NAME:
            out.append(arg)
        elif node in (Nodetype.ARRAY, Nodetype.SEQUENCE) and arg[0][0] == Nodetype.NAME:
            out.append(arg[0][1])
    return out


class TypeRegistry:
    """Complete definitions, hashes and a rosbags typestore for message types.

    Types come from the installed ``.msg`` files; a type with none falls back
    to rosbags' bundled Jazzy store. ``add_definition`` registers a bag's own
    schema text, so bags decode without the packages that wrote them.
    """

    def __init__(self):
        self.typestore = get_typestore(Stores.EMPTY)
        self._texts: dict[str, str] = {}     # type -> its own .msg text
        self._deps: dict[str, list[str]] = {}
        self._builtin = None

    # ------------------------------------------------------------ registering
    def ensure(self, type_name: str) -> str:
        """Register ``type_name`` and its dependencies; return the normalized name."""
        name = normalize(type_name)
        if name in self._texts:
            return name
        f = _interface_file(name, ".msg")
        if f is not None:
            text = f.read_text()
        else:
            text = self._builtin_text(name)
        types = get_types_from_msg(text, name)
        self._texts[name] = text
        self._deps[name] = _field_types(types[name][1])
        self._register(types)
        for dep in self._deps[name]:
            self.ensure(dep)
        return name

    def _builtin_text(self, name: str) -> str:
        if self._builtin is None:
            self._builtin = get_typestore(Stores.ROS2_JAZZY)
        if name not in self._builtin.fielddefs:
            raise SchemaError(f"no definition of {name}: no {name}.msg under share/ of "
                              f"{[str(p) for p in prefixes()]} and not a standard Jazzy type")
        full, _ = self._builtin.generate_msgdef(name, ros_version=2)
        return full.split(f"\n{DELIMITER}\n")[0] + "\n"

    def _register(self, types: dict) -> None:
        new = {k: v for k, v in types.items() if k not in self.typestore.fielddefs}
        if new:
            self.typestore.register(new)

    def add_definition(self, type_name: str, full_text: str) -> None:
        """Register the types of a complete ``ros2msg`` definition (a bag's schema)."""
        name = normalize(type_name)
        if name in self.typestore.fielddefs:
            return
        self._register(get_types_from_msg(full_text, name))

    # --------------------------------------------------------------- queries
    def definition(self, type_name: str) -> str:
        """Complete ``ros2msg`` definition: own text, then every dependency once."""
        name = self.ensure(type_name)
        order, seen = [], {name}
        stack = list(reversed(self._deps[name]))
        while stack:
            dep = stack.pop()
            if dep in seen:
                continue
            seen.add(dep)
            order.append(dep)
            stack.extend(reversed(self._deps[dep]))
        parts = [self._texts[name].rstrip("\n")]
        for dep in order:
            parts.append(f"{DELIMITER}\nMSG: {dep}\n{self._texts[dep].rstrip(chr(10))}")
        return "\n".join(parts) + "\n"

    def type_hash(self, type_name: str) -> str:
        """RIHS01 hash of the type: installed type description, else computed."""
        name = self.ensure(type_name)
        return installed_hash(name) or self.typestore.hash_rihs01(name)

    def decode(self, data: bytes | memoryview, type_name: str):
        """CDR bytes -> rosbags message object."""
        return self.typestore.deserialize_cdr(data, normalize(type_name))


@lru_cache(maxsize=None)
def installed_hash(type_name: str) -> str | None:
    """RIHS01 hash from the installed ``<Type>.json`` type description, if any."""
    f = _interface_file(type_name, ".json")
    if f is None:
        return None
    for entry in json.loads(f.read_text()).get("type_hashes", []):
        if entry.get("type_name") == normalize(type_name):
            return entry.get("hash_string")
    return None
