"""One way to run a node process: init, build, run, report bad parameters, shut down."""
from __future__ import annotations

import gc
import os
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from kickcatch_ros.settings import SettingsError


def spin(node: Node, executor=None) -> int:
    """Default body: run ``node``'s callbacks until shutdown.

    A loop of ``spin_once`` rather than ``spin()``: with rclpy 7.1.6 the
    ``EventsExecutor.spin()`` ran no callback at all here, ``spin_once`` does.
    """
    ex = executor or SingleThreadedExecutor()
    ex.add_node(node)
    while rclpy.ok(context=node.context):
        try:
            ex.spin_once(timeout_sec=0.1)
        except Exception:  # a callback racing the shutdown publishes on a dead context
            if rclpy.ok(context=node.context):
                raise
    return 0


def prepare_process(node: Node) -> None:
    """Before the loop: pin every thread to ``cpu_core`` (if declared and not -1) and
    freeze the heap built so far, so that the garbage collector never walks the
    imported libraries inside the loop (a full collection took milliseconds)."""
    core = node.get_parameter("cpu_core").value if node.has_parameter("cpu_core") else -1
    if core >= 0:
        try:
            for tid in os.listdir("/proc/self/task"):   # the DDS threads exist already
                os.sched_setaffinity(int(tid), {core})
        except OSError as exc:
            raise SettingsError(f"parameter 'cpu_core' is {core}: cannot pin to it ({exc}); "
                                f"this machine has cores 0..{(os.cpu_count() or 1) - 1}") from exc
    _fine_timer_slack()
    gc.collect()
    gc.freeze()


def _fine_timer_slack() -> None:
    """Timed waits of this thread (and of threads it creates later, such as the events
    executor's timer thread) wake within 1 us instead of Linux's default 50 us slack."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(29, ctypes.c_ulong(1000), 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


def run_node(make: Callable[[], Node], name: str, args=None,
             body: Callable[[Node], int | None] = spin) -> int:
    """Run ``body(make())`` in an initialised rclpy; return the process exit code.

    A :class:`SettingsError` while building the node prints a clear message and
    exits 2; SIGINT/shutdown exit 0 (or 130 when ``body`` was interrupted).
    """
    rclpy.init(args=args)
    node = None
    try:
        node = make()
        prepare_process(node)
        rc = body(node)
        return 0 if rc is None else rc
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0 if body is spin else 130
    except RuntimeError:
        # SIGINT during EventsExecutor.spin_once shuts the context down under it, and it
        # raises a bare pybind11 RuntimeError instead of ExternalShutdownException
        if rclpy.ok():
            raise
        return 0 if body is spin else 130
    except SettingsError as exc:
        print(f"{name}: parameter error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
