"""YAML text laid out as rosbag2 writes it (yaml-cpp's block emitter), for bag metadata.

rosbag2 writes ``metadata.yaml`` (rosbag2_storage/src/rosbag2_storage/
metadata_io.cpp, ``write_metadata``), the ``serialized_metadata`` of the MCAP
``rosbag2`` metadata record (rosbag2_storage_mcap/src/mcap_storage.cpp,
``update_metadata``) and each channel's ``offered_qos_profiles``
(rosbag2_storage/src/rosbag2_storage/qos.cpp, ``serialize_rclcpp_qos_vector``)
with yaml-cpp's default emitter. Its layout, which :func:`dump` follows:

* block style, indent 2; a sequence under a key is indented by 2
  (``key:`` then ``  - item``), the entries of a mapping in a sequence
  follow the ``- ``;
* an empty sequence is ``[]`` and an empty mapping ``{}`` on the next line
  (``topics_with_message_count:`` / ``  []``), a null is ``~``;
* booleans ``true``/``false``, integers in decimal;
* a string is plain unless it cannot be (empty, ``~``/``null``, a leading
  indicator, ``": "``, ``" #"``, a line break, a trailing space, ...), then
  double-quoted with ``\\"``, ``\\\\``, ``\\n``... escapes; no line is ever
  folded. Beyond yaml-cpp, a string a YAML 1.1 reader would take for
  another type (``true``, ``12``, ``1e3``) is quoted too, so PyYAML and
  rosbags read back strings;
* no newline after the last line.
"""
from __future__ import annotations

from functools import lru_cache

import yaml

_INDICATORS = set(",[]{}#&*!|>'\"%@`")
_NULLS = {"~", "null", "Null", "NULL"}
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r",
            "\b": "\\b", "\f": "\\f"}


@lru_cache(maxsize=4096)         # the same names and policies recur in every document
def _plain_ok(s: str) -> bool:
    """yaml-cpp's IsValidPlainScalar (block context), kept to printable ASCII."""
    if not s or s in _NULLS or s[0] in _INDICATORS or s[0] in " \t\r\n":
        return False
    if s[0] in "-?:" and (len(s) == 1 or s[1] in " \t\r\n"):
        return False
    if s[-1] == " " or s.endswith(":") or ": " in s or " #" in s:
        return False
    if any(not (" " <= c <= "~") for c in s):       # tab, breaks, controls, non-ASCII
        return False
    try:                                             # read back as this same string
        return yaml.safe_load(s) == s
    except yaml.YAMLError:
        return False


def _quoted(s: str) -> str:
    """yaml-cpp's double-quoted string (WriteDoubleQuotedString), DEL escaped too."""
    out = []
    for c in s:
        if c in _ESCAPES:
            out.append(_ESCAPES[c])
        elif ord(c) < 0x20 or 0x7F <= ord(c) <= 0xA0 or c == "\ufeff":
            code = ord(c)
            out.append(f"\\x{code:02x}" if code <= 0xFF else f"\\u{code:04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def scalar(value) -> str:
    """One scalar as yaml-cpp writes it."""
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    s = str(value)
    return s if _plain_ok(s) else _quoted(s)


def _block(node, indent: int) -> list[str]:
    """Lines of a collection node whose first line starts at column ``indent``."""
    pad = " " * indent
    if isinstance(node, dict):
        if not node:
            return [pad + "{}"]
        lines = []
        for key, value in node.items():
            head = f"{pad}{scalar(key)}:"
            if isinstance(value, (dict, list)):
                lines.append(head)
                lines.extend(_block(value, indent + 2))
            else:
                lines.append(f"{head} {scalar(value)}")
        return lines
    if isinstance(node, (list, tuple)):
        if not node:
            return [pad + "[]"]
        lines = []
        for item in node:
            if isinstance(item, (dict, list, tuple)) and item:
                sub = _block(item, indent + 2)
                lines.append(f"{pad}- {sub[0][indent + 2:]}")
                lines.extend(sub[1:])
            elif isinstance(item, (dict, list, tuple)):
                lines.append(f"{pad}- {'{}' if isinstance(item, dict) else '[]'}")
            else:
                lines.append(f"{pad}- {scalar(item)}")
        return lines
    return [pad + scalar(node)]


def dump(node) -> str:
    """``node`` (mappings, sequences, scalars) as yaml-cpp's ``YAML::Dump`` writes it."""
    return "\n".join(_block(node, 0))
