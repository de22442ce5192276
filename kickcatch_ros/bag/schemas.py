"""Message definitions and type hashes for bags, from the installed interfaces (no rclpy).

rosbag2 embeds every topic's *complete* message definition in the MCAP
schema (encoding ``ros2msg``). We build it byte for byte as rosbag2 Jazzy's
recorder does (rosbag2_cpp/src/rosbag2_cpp/message_definitions/
local_message_definition_source.cpp, ``get_full_text``, ``delimiter`` and
``parse_msg_dependencies``; rosbag2 docs/message_definition_encoding.md):

* the root type's ``.msg`` file exactly as installed, then, depth first,
  each dependency not written yet as ``"\n" + "=" * 80 + "\n" +
  "MSG: " + name + "\n" + <its .msg file>``;
* a type's dependencies are the field types of its ``.msg`` text (the first
  word of a line, array brackets dropped), primitives left out, named **as
  the field spells them**: ``std_msgs/Header`` stays ``std_msgs/Header``
  (never ``std_msgs/msg/Header``), a bare ``Vector3`` becomes
  ``<own package>/Vector3``;
* each type's dependencies are visited in sorted order (rosbag2 keeps them
  in a ``std::set<std::string>``), and a name is written once per schema.

Foxglove's parser (``@foxglove/rosmsg``) resolves a field type only against
a ``MSG:`` line spelled like the field, so this spelling is what makes bags
open there (tests/bag/test_bag_foxglove.py). Definitions come from the ``.msg``
files the ROS prefix installs (``<prefix>/share/<pkg>/msg/``), custom
``kickcatch_interfaces`` included; the RIHS01 type hash from the ``.json``
type description rosidl installs beside them, falling back to rosbags' own
hash computation (they agree; tests check it). Bags of older writers (with
``MSG: pkg/msg/Type`` lines) still decode: rosbags reads both spellings.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.base import Nodetype

DELIMITER = "=" * 80
SCHEMA_ENCODING = "ros2msg"
MAX_DEPTH = 50    # ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH

# rosbag2's MSG_FIELD_TYPE_REGEX and PRIMITIVE_TYPES (local_message_definition_source.cpp):
# at the start of the text or of a line, optional whitespace, the type, optional array
# brackets, whitespace. re.ASCII: \s is the C locale's whitespace, as std::regex has it.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+", re.ASCII)
PRIMITIVE_TYPES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8",
                             "int16", "uint16", "int32", "uint32", "int64", "uint64", "string"})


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


def msg_dependencies(text: str, package: str) -> list[str]:
    """Dependencies of a ``.msg`` text by rosbag2's rule: spelled as in the fields, sorted.

    A bare type name gets ``package/`` in front; primitives are left out
    (rosbag2_cpp ``parse_msg_dependencies``, a ``std::set`` hence the order).
    """
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def delimiter(name: str) -> str:
    """The line pair rosbag2 puts before a dependency's text (``delimiter``), with its newline."""
    return f"{DELIMITER}\nMSG: {name}\n"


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
        self._texts: dict[str, str] = {}     # type -> its own .msg text, as installed
        self._deps: dict[str, list[str]] = {}     # type -> its field types (normalized)
        self._spelled: dict[str, list[str]] = {}  # type -> rosbag2's dependency names
        self._builtin = None

    # ------------------------------------------------------------ registering
    def ensure(self, type_name: str) -> str:
        """Register ``type_name`` and its dependencies; return the normalized name."""
        name = normalize(type_name)
        if name in self._texts:
            return name
        f = _interface_file(name, ".msg")
        if f is not None:
            text = f.read_bytes().decode("utf-8")   # byte for byte (no newline translation)
        else:
            text = self._builtin_text(name)
        types = get_types_from_msg(text, name)
        self._texts[name] = text
        self._deps[name] = _field_types(types[name][1])
        self._spelled[name] = msg_dependencies(text, name.split("/")[0])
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
        """Complete ``ros2msg`` definition, as rosbag2 Jazzy writes it (module docstring)."""
        return self._full_text(type_name)[0]

    def dependencies(self, type_name: str) -> list[str]:
        """The ``MSG:`` names of ``type_name``'s definition, in the order it lists them."""
        return self._full_text(type_name)[1]

    def _full_text(self, type_name: str) -> tuple[str, list[str]]:
        """rosbag2's ``get_full_text`` for a ``.msg`` type: (text, dependency names in order)."""
        name = self.ensure(type_name)
        order: list[str] = []      # dependency names as spelled; the root is not among them

        def append(t: str, depth: int) -> str:
            if depth <= 0:
                raise SchemaError(f"definition of {name} nests deeper than {MAX_DEPTH} types")
            t = self.ensure(t)
            out = [self._texts[t]]
            for dep in self._spelled[t]:
                if dep not in order:
                    order.append(dep)
                    out += ["\n", delimiter(dep), append(dep, depth - 1)]
            return "".join(out)

        return append(name, MAX_DEPTH), order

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
