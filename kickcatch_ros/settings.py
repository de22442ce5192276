"""Typed, validated settings from ROS 2 parameter YAML files.

A parameter file has the ROS 2 form ``node_name: {ros__parameters: {...}}``;
the wildcard name ``/**`` applies to every node. Nested dictionaries become
dotted parameter names (``magnetic.piezo.mass_kg``), exactly as rcl flattens
them, so the same file feeds ``--ros-args --params-file`` and the in-process
core. No rclpy here: nodes turn :class:`ParamSpec` into ROS descriptors.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import ClassVar
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

PARAMS_DIR = Path(__file__).resolve().parent.parent / "params"


class _RclLoader(yaml.SafeLoader):
    """YAML loader that reads numbers as rcl does (``1e6`` is a float, not a string)."""


_RclLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$|"
               r"^[-+]?[0-9][0-9_]*\.[0-9_]*$|^[-+]?\.[0-9_]+$|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"),
    list("-+0123456789."))


class SettingsError(ValueError):
    """A parameter is missing, of the wrong type, or out of range."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``float[]``,
    ``str[]``. ``lo``/``hi`` bound numbers (and every element of a float
    array); ``choices`` restricts strings. ``doc`` gives the SI unit and the
    paper reference, and becomes the ROS parameter description.
    """

    name: str
    kind: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    default: Any = None

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to this kind, or raise SettingsError."""
        if self.kind == "float":
            value = _number(self.name, value)
            self._range(value)
        elif self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise SettingsError(f"parameter '{self.name}' must be an integer, got {value!r}")
            self._range(value)
        elif self.kind == "bool":
            if not isinstance(value, bool):
                raise SettingsError(f"parameter '{self.name}' must be true or false, got {value!r}")
        elif self.kind == "str":
            if not isinstance(value, str):
                raise SettingsError(f"parameter '{self.name}' must be a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise SettingsError(
                    f"parameter '{self.name}' is '{value}', expected one of {list(self.choices)}")
        elif self.kind == "float[]":
            if not isinstance(value, (list, tuple)) or not value:
                raise SettingsError(f"parameter '{self.name}' must be a non-empty list, got {value!r}")
            value = tuple(_number(self.name, v) for v in value)
            for v in value:
                self._range(v)
        elif self.kind == "str[]":
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise SettingsError(f"parameter '{self.name}' must be a list of strings, got {value!r}")
            value = tuple(value)
        else:  # pragma: no cover - a programming error in a spec table
            raise AssertionError(self.kind)
        return value

    def _range(self, v: float) -> None:
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise SettingsError(
                f"parameter '{self.name}' = {v!r} is outside [{self.lo}, {self.hi}] ({self.doc})")


# Process-level parameters every real-time node declares (kickcatch_ros.ros.runner applies them).
PROCESS_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("cpu_core", "int", "CPU core this process (all its threads) runs on; -1 = any",
              -1, 1023, default=-1),
)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"parameter '{name}' must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise SettingsError(f"parameter '{name}' must be finite, got {value!r}")
    return value


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {dotted.name: value}, as rcl flattens parameter YAML."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def load_param_file(path: str | Path, node_name: str) -> dict[str, Any]:
    """Flat parameters that ``node_name`` receives from one ROS 2 YAML file.

    The wildcard section ``/**`` applies first, then ``node_name`` or
    ``/node_name`` override it, as rcl does.
    """
    path = Path(path)
    try:
        doc = yaml.load(path.read_text(), Loader=_RclLoader)  # noqa: S506 - a SafeLoader
    except (OSError, yaml.YAMLError) as exc:
        raise SettingsError(f"cannot read parameter file {path}: {exc}") from exc
    if not isinstance(doc, Mapping):
        raise SettingsError(f"parameter file {path} is not a mapping of node names")
    flat: dict[str, Any] = {}
    for key in ("/**", node_name, "/" + node_name.lstrip("/")):
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, Mapping) or "ros__parameters" not in section:
            raise SettingsError(f"{path}: section '{key}' has no 'ros__parameters'")
        flat.update(flatten(section["ros__parameters"] or {}))
    return flat


def load_params(files: Iterable[str | Path], node_name: str) -> dict[str, Any]:
    """Merge several parameter files in order (later files win)."""
    flat: dict[str, Any] = {}
    for f in files:
        flat.update(load_param_file(f, node_name))
    return flat


def validated(flat: Mapping[str, Any], specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Check every spec against ``flat``; missing values take the spec default."""
    out: dict[str, Any] = {}
    for spec in specs:
        if spec.name in flat:
            out[spec.name] = spec.check(flat[spec.name])
        elif spec.default is not None:
            out[spec.name] = spec.check(spec.default)
        else:
            raise SettingsError(f"parameter '{spec.name}' is missing ({spec.doc})")
    return out


@dataclass(frozen=True)
class SampledSettings:
    """Validated parameters of a sampled plant; ``RATE_KEY`` names its sample rate (Hz)."""

    RATE_KEY: ClassVar[str] = "sample_rate_hz"
    values: Mapping[str, Any]

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    @property
    def dt_ns(self) -> int:
        """Sample period in whole nanoseconds (message stamps are integer ns)."""
        return round(1e9 / self.values[self.RATE_KEY])

    @property
    def dt(self) -> float:
        """Sample period, s (exactly dt_ns, so stamps and plant time agree)."""
        return self.dt_ns * 1e-9
