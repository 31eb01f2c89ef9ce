"""What every destruction_sim node shares, by job, in one import.

* ``params``: ``declare`` (descriptor with unit and range), ``overrides``,
  ``check_unknown_parameters``, ``ParameterError``, numba threads;
* ``lockstep``: ``FrameAcker``, ``Lockstep``, ``FrameGate``, ``steady_clock``;
* ``lifecycle``: ``run_node`` (each console script's ``main()``), ``teardown_watchdog``,
  ``write_report``, ``stamp_seconds``.

Nodes import from here or from the module of the job.
"""
from __future__ import annotations

from .lifecycle import (TEARDOWN_LIMIT_S, pin_discovery_to_loopback, run_node, stamp_seconds,
                        teardown_watchdog, write_report)
from .lockstep import (ACK_TOPIC, DELIVERY_WAIT_S, REJOIN_MARGIN_S, REJOIN_MATCH_LIMIT_S,
                       REJOIN_STALL_S, FrameAcker, FrameGate, Lockstep, match_report,
                       parse_match_report, steady_clock)
from .params import (ParameterError, check_unknown_parameters, declare, declare_threads,
                     overrides, use_threads)

__all__ = ["ParameterError", "declare", "declare_threads", "use_threads", "overrides",
           "check_unknown_parameters", "FrameAcker", "Lockstep", "FrameGate",
           "match_report", "parse_match_report", "steady_clock", "ACK_TOPIC", "DELIVERY_WAIT_S",
           "REJOIN_MARGIN_S", "REJOIN_MATCH_LIMIT_S", "REJOIN_STALL_S", "run_node",
           "teardown_watchdog", "write_report", "stamp_seconds", "pin_discovery_to_loopback",
           "TEARDOWN_LIMIT_S"]
