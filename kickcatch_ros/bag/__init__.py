"""rosbag2 bags in MCAP storage: write, read, check, recover, export, plot (no rclpy).

The ROS side (subscribing, publishing) lives in ``kickcatch_ros.ros.recorder_node``
and ``kickcatch_ros.ros.replayer_node``; this package is plain Python on the
``mcap`` and ``rosbags`` libraries, so bags are analysed without a ROS graph.
Names are imported on first use, so ``kickcatch --help`` does not load them.
"""
from importlib import import_module

_EXPORTS = {"Bag": "reader", "BagError": "reader", "BagMessage": "reader", "rebuild": "reader",
            "BagWriter": "writer", "BagWriteError": "writer"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"kickcatch_ros.bag.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'kickcatch_ros.bag' has no attribute {name!r}")
