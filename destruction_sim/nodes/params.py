"""Node parameters: declared up front with a description, a unit and a range; typos refused.

Contract
--------
* ``declare(node, name, default, description, lo=None, hi=None, choices=None, unit=None)``
  declares a parameter with a ``ParameterDescriptor`` (description, ``unit`` prefixed to it
  as ``[unit]``, integer or floating-point range, ``choices`` as additional constraints) and
  returns its value. A value given on the command line or in a params file outside the
  range (or not one of ``choices``) raises ``ParameterError`` naming the parameter, the
  value and the range.
* ``overrides(node, prefix)`` returns the parameter overrides the node was started with
  (``--params-file``, ``-p``) under ``prefix`` as a flat ``{dotted.name: value}`` dict:
  the EDEM node hands the scene part of it to ``core.scene``.
* ``check_unknown_parameters(node)`` refuses overrides the node does not declare, naming
  the closest declared ones.
* ``declare_threads`` / ``use_threads``: the numba thread count of a node's kernels.
"""
from __future__ import annotations

import difflib
from typing import Any, Iterable

import numba

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from destruction_sim.core.threads import auto_threads

__all__ = ["ParameterError", "declare", "declare_threads", "use_threads", "overrides",
           "check_unknown_parameters"]


class ParameterError(ValueError):
    """A node parameter is missing, of the wrong type or out of its range."""


def declare(node: Node, name: str, default: Any, description: str, lo: float | None = None,
            hi: float | None = None, choices: Iterable[str] | None = None, unit: str | None = None) -> Any:
    """Declare ``name`` with a descriptor and return its (validated) value."""
    desc = ParameterDescriptor(description=(f"[{unit}] " if unit else "") + description)
    if lo is not None or hi is not None:
        if isinstance(default, bool):
            raise TypeError("a range on a bool parameter")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    if choices is not None:
        choices = list(choices)
        desc.additional_constraints = "one of: " + ", ".join(choices)
    # Validate the override ourselves first: rclpy's own range refusal at declare time
    # does not say which range was violated.
    ov = node._parameter_overrides.get(name)  # noqa: SLF001 (the one place we read it)
    if ov is not None:
        _check(name, ov.value, default, lo, hi, choices)
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as e:  # rclpy raises several types here (type mismatch, range)
        raise ParameterError(f"parameter '{name}': {e}") from None
    _check(name, value, default, lo, hi, choices)
    return value


def declare_threads(node: Node) -> int:
    """Declare ``threads`` (numba threads for the node's kernels) and return the count to
    use (``core.threads.auto_threads``: 0 = auto, 1 on machines with fewer than 4 cores).
    Call ``use_threads`` with it in the thread that runs the kernels (numba's setting is
    per thread)."""

    return auto_threads(declare(node, "threads", 0, "numba threads for this node's kernels (0 = auto: "
                                "all cores on >= 4 cores, 1 on fewer)", 0, 4096))


def use_threads(n: int) -> None:
    """numba.set_num_threads(n) for the calling thread (cheap; call before the kernels)."""

    numba.set_num_threads(n)


def _check(name, value, default, lo, hi, choices):
    if isinstance(default, bool) and not isinstance(value, bool):
        raise ParameterError(f"parameter '{name}' must be a bool, got {value!r}")
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ParameterError(f"parameter '{name}' must be a number, got {value!r}")
        if value != value:
            raise ParameterError(f"parameter '{name}' is NaN")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ParameterError(f"parameter '{name}' = {value} is outside its range [{lo}, {hi}]")
    if choices is not None and value not in choices:
        raise ParameterError(f"parameter '{name}' = {value!r} is not one of {', '.join(choices)}")


def overrides(node: Node, prefix: str = "", exclude: Iterable[str] = ()) -> dict[str, Any]:
    """The node's start-up parameter overrides under ``prefix`` (dotted names, prefix removed)."""
    out = {}
    skip = set(exclude)
    for name, p in node._parameter_overrides.items():  # noqa: SLF001
        if name in skip or name in ("use_sim_time",) or not name.startswith(prefix):
            continue
        if p.type_ == Parameter.Type.NOT_SET:
            continue
        v = p.value
        out[name[len(prefix):]] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
    return out


def check_unknown_parameters(node: Node) -> None:
    """Refuse parameters given to ``node`` (params file section, ``-p``) that it does not
    declare: a typo in a YAML key is reported with the closest names, never ignored. Nodes
    that take free-form keys and check them themselves (edem_node: the scene) set
    ``accepts_undeclared_parameters = True``; ``qos_overrides.*`` is rclpy's own."""
    if getattr(node, "accepts_undeclared_parameters", False):
        return
    given = getattr(node, "_parameter_overrides", None) or {}
    bad = sorted(n for n in given if not node.has_parameter(n) and not n.startswith("qos_overrides."))
    if not bad:
        return
    names = sorted(node._parameters)  # declared names (rclpy keeps them here)
    hints = []
    for n in bad:
        close = difflib.get_close_matches(n, names, n=2)
        hints.append(f"'{n}'" + (f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""))
    raise ParameterError(f"{node.get_name()}: unknown parameter{'s' if len(bad) > 1 else ''} {', '.join(hints)}; "
                         f"its parameters: {', '.join(n for n in names if n != 'use_sim_time')}")

