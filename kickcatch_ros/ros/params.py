"""Declare :class:`~kickcatch_ros.settings.ParamSpec` tables as ROS parameters.

Defaults come from the project's parameter YAML (installed in
``share/kickcatch_ros/params``), so a node started without a params file
still has every value; ``--params-file`` and ``-p`` override them as usual.
Each parameter gets a descriptor with its unit, paper reference and range.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.node import Node

from kickcatch_ros.settings import PARAMS_DIR, ParamSpec, load_params

_TYPES = {
    "float": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "str": ParameterType.PARAMETER_STRING,
    "float[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "str[]": ParameterType.PARAMETER_STRING_ARRAY,
}


def default_files(names: Iterable[str]) -> list[Path]:
    """The project's parameter files ``names`` (e.g. 'magnetic_actuator.yaml')."""
    return [PARAMS_DIR / n for n in names]


def descriptor(spec: ParamSpec, read_only: bool) -> ParameterDescriptor:
    """ROS descriptor of one spec: type, description (unit, paper ref), range."""
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind], read_only=read_only,
                            description=spec.doc)
    if spec.choices:
        d.additional_constraints = f"one of {list(spec.choices)}"
    if spec.kind == "float" and spec.lo is not None and spec.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo),
                                                     to_value=float(spec.hi), step=0.0)]
    elif spec.kind == "int" and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    return d


def declare(node: Node, specs: Iterable[ParamSpec], defaults: dict[str, Any],
            read_only: bool = True) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` with ``defaults``; return the flat values in force."""
    out: dict[str, Any] = {}
    for spec in specs:
        value = defaults.get(spec.name, spec.default)
        if isinstance(value, tuple):
            value = list(value)
        param = node.declare_parameter(spec.name, value, descriptor(spec, read_only))
        out[spec.name] = param.value
    return out


def file_defaults(node_name: str, names: Iterable[str]) -> dict[str, Any]:
    """Flat defaults for ``node_name`` from the project's parameter files."""
    return load_params(default_files(names), node_name)


def declare_magnetic(node: Node, defaults: dict[str, Any]) -> dict[str, Any]:
    """Declare the magnetic actuator's parameters (Tables 1-3, every Table 2 setup)."""
    from kickcatch_ros.magnetic.params import ACTUATOR_SPECS, setup_specs
    flat = declare(node, ACTUATOR_SPECS, defaults)
    for name in flat["magnetic.setups.names"]:
        flat |= declare(node, setup_specs(name), defaults)
    return flat
