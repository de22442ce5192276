"""Test set-up: ROS environment of this run and shared fixtures.

The environment is fixed before anything imports rclpy: the venv prefix on
AMENT_PREFIX_PATH, DDS discovery on localhost only, and a ROS domain that no
other run on this machine holds, so concurrent runs never cross-talk.
"""
from __future__ import annotations

import os

from kickcatch_ros.rosenv import isolated_env

os.environ.update(isolated_env())

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def setup1():
    """Setup 1 actuator parameters (Table 2)."""
    from kickcatch_ros.magnetic.params import load_actuator
    return load_actuator("setup1")


@pytest.fixture(scope="session")
def forces1(setup1):
    """Force tables of Setup 1 (computed once, then cached on disk)."""
    from kickcatch_ros.magnetic.forces import load_forces
    return load_forces(setup1)


@pytest.fixture
def ros_context():
    """A private, initialised rclpy Context, shut down afterwards."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    if ctx.ok():
        rclpy.shutdown(context=ctx)
