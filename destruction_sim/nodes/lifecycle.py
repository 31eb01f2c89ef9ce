"""Process lifecycle of a node: main(), signals, clean shutdown, reports.

Contract
--------
* ``run_node(factory, spin=None, args=None)`` is each console script's ``main()``:
  discovery pinned to loopback unless the caller set it on purpose, ``rclpy.init`` with the
  process's arguments (``--ros-args -p name:=value --params-file FILE -r from:=to`` as
  ``ros2 run`` passes them), unknown parameters refused, clean shutdown on SIGINT/SIGTERM
  (``node.close()`` runs with a live context), exit status 0, 2 for a bad parameter or
  input, 1 for a crash.
* ``teardown_watchdog(rc)``: exit with ``rc`` if the DDS teardown after it hangs.
* ``write_report(path, report)``: a node's JSON report, written atomically.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import traceback
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .params import ParameterError, check_unknown_parameters

__all__ = ["run_node", "teardown_watchdog", "write_report", "pin_discovery_to_loopback",
           "stamp_seconds", "TEARDOWN_LIMIT_S"]


def stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def pin_discovery_to_loopback() -> None:
    """Default discovery to this machine; a caller that set the range keeps it."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


TEARDOWN_LIMIT_S = 15.0   # s a node may take to destroy its DDS entities after its data is safe


def teardown_watchdog(rc: int, limit_s: float = TEARDOWN_LIMIT_S) -> None:
    """Exit with ``rc`` if the DDS teardown that follows hangs. Call it once reports, bags and
    videos are written. Fast DDS 2.14 can spin forever at 100 % CPU in delete_participant
    (DomainParticipant::set_listener waits for an in-flight listener callback; seen here:
    a bag_player spun for 52 minutes after its test had gone; eProsima/Fast-DDS#6513)."""

    def fire():
        time.sleep(limit_s)
        sys.stderr.write(f"{sys.argv[0].rsplit('/', 1)[-1]}: DDS teardown hung for {limit_s:.0f} s; exiting\n")
        sys.stderr.flush()
        os._exit(rc)

    threading.Thread(target=fire, name="teardown-watchdog", daemon=True).start()


def run_node(factory: Callable[[], Node], spin: Callable[[Node, Callable[[], bool]], None] | None = None,
             args: list[str] | None = None) -> int:
    """Shared ``main()``: init, build the node, spin until SIGINT/SIGTERM (or run
    ``spin(node, should_stop)``), then ``node.close()`` and a clean shutdown."""
    pin_discovery_to_loopback()
    # Our own SIGINT/SIGTERM handling: rclpy's would shut the context down under the spin
    # loop, and close() (reports, video, bag) needs a live context.
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum     # only a flag: never interrupt a kernel or a write half-way

    old = {sg: signal.signal(sg, on_signal) for sg in (signal.SIGINT, signal.SIGTERM)}
    node = None
    rc = 0
    try:
        node = factory()
        check_unknown_parameters(node)
        should_stop = lambda: stop["signal"] is not None  # noqa: E731
        if spin is not None:
            spin(node, should_stop)
        else:
            ex = SingleThreadedExecutor(context=node.context)
            ex.add_node(node)
            while not should_stop() and rclpy.ok(context=node.context):
                ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 0
    except ParameterError as e:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: {e}", file=sys.stderr)
        rc = 2
    except (ValueError, FileNotFoundError) as e:
        print(f"{sys.argv[0].rsplit('/', 1)[-1]}: error: {e}", file=sys.stderr)
        rc = 2
    except Exception:  # noqa: BLE001 - report and exit non-zero
        traceback.print_exc()
        rc = 1
    finally:
        if node is not None:
            closer = getattr(node, "close", None)
            if closer is not None:
                try:
                    closer()
                except Exception:  # noqa: BLE001
                    traceback.print_exc()
                    rc = rc or 1
            teardown_watchdog(rc)
            node.destroy_node()
        rclpy.try_shutdown()
        for sg, h in old.items():
            signal.signal(sg, h)
    return rc


def write_report(path: str, report: dict) -> None:
    """Write a node's JSON report (``report_file`` parameter) atomically."""
    if not path:
        return
    p = os.fspath(path)
    tmp = p + ".tmp"
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    os.replace(tmp, p)
