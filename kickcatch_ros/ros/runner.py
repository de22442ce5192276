"""One way to run a node process: init, build, run, report bad parameters, shut down."""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from typing import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from kickcatch_ros.settings import SettingsError


# Set by the first SIGINT/SIGTERM of a node run with run_node(graceful=True): its loops end
# between two callbacks, so no callback is cut by a KeyboardInterrupt or a dead context.
STOP = threading.Event()


def running(node: Node) -> bool:
    """True until shutdown or the first stop signal."""
    return rclpy.ok(context=node.context) and not STOP.is_set()


def _on_signal(signum, frame) -> None:
    if STOP.is_set():
        raise KeyboardInterrupt    # a second signal: stop at once
    STOP.set()


def spin(node: Node, executor=None) -> int:
    """Default body: run ``node``'s callbacks until shutdown.

    A loop of ``spin_once`` rather than ``spin()``: with rclpy 7.1.6 the
    ``EventsExecutor.spin()`` ran no callback at all here, ``spin_once`` does.
    """
    ex = executor or SingleThreadedExecutor()
    ex.add_node(node)
    while running(node):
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


def parameter_error(exc: Exception) -> str:
    """One line ``parameter 'NAME': why`` from rclpy's exceptions (which end in ': NAME'),
    a parameter-file error of rclpy.init, or a :class:`SettingsError` (already one line)."""
    text = " ".join(str(exc).split())
    if isinstance(exc, ParameterException) and ": " in text:
        why, name = text.rsplit(": ", 1)
        why = why.split("Reason: ", 1)[-1]
        return f"parameter '{name}': {why}"
    if "params file" in text:
        return "parameter file: " + text.split(", at ", 1)[0].removeprefix("failed to initialize rcl: ")
    return text


def run_node(make: Callable[[], Node], name: str, args=None,
             body: Callable[[Node], int | None] = spin, graceful: bool = True) -> int:
    """Run ``body(make())`` in an initialised rclpy; return the process exit code.

    A bad parameter (a :class:`SettingsError`, rclpy's range and type checks, an
    unreadable parameter file) prints one line ``NAME: error: parameter ...: why`` and
    exits 2; SIGINT/shutdown exit 0 (or 130 when ``body`` was interrupted).
    ``graceful``: the first SIGINT/SIGTERM sets :data:`STOP` (``body`` loops on
    :func:`running`) instead of raising KeyboardInterrupt inside a callback.
    """
    try:
        if graceful:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, _on_signal)
        else:
            rclpy.init(args=args)
    except RuntimeError as exc:           # rclpy's RCLError: e.g. a missing params file
        print(f"{name}: error: {parameter_error(exc)}", file=sys.stderr)
        return 2
    node = None
    try:
        node = make()
        prepare_process(node)
        rc = body(node)
        if STOP.is_set() and body is not spin:
            return 130 if rc else 0
        return 0 if rc is None else rc
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0 if body is spin else 130
    except RuntimeError:
        # SIGINT during EventsExecutor.spin_once shuts the context down under it, and it
        # raises a bare pybind11 RuntimeError instead of ExternalShutdownException
        if rclpy.ok():
            raise
        return 0 if body is spin else 130
    except (SettingsError, ParameterException) as exc:
        print(f"{name}: error: {parameter_error(exc)}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
