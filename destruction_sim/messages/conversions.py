"""numpy <-> ROS message array fields, fast, in one place.

Contract
--------
Every node converts large arrays through this module and nowhere else.

* ``put(msg, field, array)`` stores a numpy array (any shape, any numeric dtype) in a
  sequence field of a generated rclpy message: it is cast to the field's element type
  (``float32[]`` -> ``'f'``, ``uint32[]`` -> ``'I'``, ...), flattened in C order and
  copied *as bytes* into an ``array.array``. Building ``array.array('f', ndarray)`` from
  an ndarray iterates element by element in Python and is ~50x slower for 1e5 elements;
  ``frombytes`` is one memcpy.
* ``get(msg, field, shape=None, dtype=None)`` returns a read-only numpy view of the
  field's buffer (``np.frombuffer``: no copy) reshaped to ``shape`` (``-1`` allowed, e.g.
  ``(-1, 3)`` for the "3N" layouts of destruction_sim_msgs). Copy it if you keep it past
  the message's lifetime or need to write.
* Values that do not fit the field type are refused (``ConversionError``, a ValueError)
  instead of silently wrapping: negative ids into ``uint32[]``, non-finite values into an
  integer field, an array whose length disagrees with ``count``.

Layouts follow the .msg comments: ``3N`` = x0 y0 z0 x1 ..., ``4N`` quaternions x y z w.
"""
from __future__ import annotations

import array
from typing import Any, Iterable

import numpy as np

from destruction_sim.core.cells import CellGeometry

__all__ = ["ConversionError", "put", "get", "field_typecode", "check_count"]


class ConversionError(ValueError):
    """An array cannot be stored in, or read from, a message field as asked."""


# rosidl sequence element type -> (array.array typecode, numpy dtype)
_TYPES = {
    "float": ("f", np.float32),
    "double": ("d", np.float64),
    "int8": ("b", np.int8),
    "uint8": ("B", np.uint8),
    "octet": ("B", np.uint8),
    "int16": ("h", np.int16),
    "uint16": ("H", np.uint16),
    "int32": ("i", np.int32),
    "uint32": ("I", np.uint32),
    "int64": ("q", np.int64),
    "uint64": ("Q", np.uint64),
}

_field_cache: dict[tuple[type, str], tuple[str, Any]] = {}


def field_typecode(msg_or_type: Any, field: str) -> tuple[str, Any]:
    """Return (array typecode, numpy dtype) of the sequence field ``field``."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    key = (cls, field)
    hit = _field_cache.get(key)
    if hit is not None:
        return hit
    types = cls.get_fields_and_field_types()
    if field not in types:
        raise ConversionError(f"{cls.__name__} has no field '{field}' (fields: {', '.join(types)})")
    t = types[field]
    if not t.startswith("sequence<") or not t.endswith(">"):
        raise ConversionError(f"{cls.__name__}.{field} is '{t}', not a numeric sequence")
    elem = t[len("sequence<"):-1].split(",")[0].strip()
    if elem not in _TYPES:
        raise ConversionError(f"{cls.__name__}.{field} holds '{elem}', which is not numeric")
    _field_cache[key] = _TYPES[elem]
    return _TYPES[elem]


def put(msg: Any, field: str, values: Any) -> None:
    """Store ``values`` (array-like) in the sequence field ``field`` of ``msg``."""
    code, dtype = field_typecode(msg, field)
    src = np.asarray(values)
    if src.dtype != dtype:
        if np.issubdtype(dtype, np.integer):
            if src.size and not np.issubdtype(src.dtype, np.integer):
                if not np.all(np.isfinite(src)):
                    raise ConversionError(f"{type(msg).__name__}.{field}: non-finite value for an integer field")
            if src.size:
                info = np.iinfo(dtype)
                lo, hi = src.min(), src.max()
                if lo < info.min or hi > info.max:
                    raise ConversionError(
                        f"{type(msg).__name__}.{field}: values in [{lo}, {hi}] do not fit {np.dtype(dtype).name}")
        src = src.astype(dtype)
    buf = array.array(code)
    if src.size:
        buf.frombytes(np.ascontiguousarray(src).reshape(-1).view(np.uint8))
    setattr(msg, field, buf)


def get(msg: Any, field: str, shape: Iterable[int] | None = None) -> np.ndarray:
    """Zero-copy, read-only numpy view of the sequence field ``field`` of ``msg``."""
    _, dtype = field_typecode(msg, field)
    raw = getattr(msg, field)
    out = np.frombuffer(raw, dtype=dtype) if len(raw) else np.zeros(0, dtype=dtype)
    if shape is not None:
        shape = tuple(shape)
        try:
            out = out.reshape(shape)
        except ValueError:
            raise ConversionError(
                f"{type(msg).__name__}.{field}: {out.size} values cannot be laid out as {shape}") from None
    out.flags.writeable = False
    return out


def check_count(msg: Any, layout: dict[str, int], count_field: str = "count") -> int:
    """Check that every array in ``layout`` (field -> values per item) has ``count`` items.

    Messages from other software are not trusted: a states message whose ``positions``
    holds 3N-1 values is refused with the field named, never read past its end.
    """
    n = int(getattr(msg, count_field))
    for field, per in layout.items():
        got = len(getattr(msg, field))
        if got != n * per:
            raise ConversionError(
                f"{type(msg).__name__}.{field} has {got} values, expected {per} x {count_field}={n} = {n * per}")
    return n


def geometry_from_msg(msg):
    """``ElementGeometry`` message -> ``core.cells.CellGeometry`` (float64 copies) plus
    ``(spring_elements (S,2) int64, radii (N,), masses (N,), object_ids (N,))``."""
    n = int(msg.element_count)
    check = {"object_ids": 1, "radii": 1, "masses": 1, "initial_positions": 3, "cell_volumes": 1}
    check_count(msg, check, "element_count")
    if len(msg.cell_vertex_offsets) != n + 1 or len(msg.cell_face_offsets) != n + 1:
        raise ConversionError("ElementGeometry: cell offsets must have element_count + 1 entries")
    nv = len(msg.vertex_positions) // 3
    nf = len(msg.face_normals) // 3
    for f, per, cnt in (("vertex_elements", 4, nv), ("vertex_relative", 12, nv),
                        ("face_neighbors", 1, nf), ("face_springs", 1, nf)):
        if len(getattr(msg, f)) != per * cnt:
            raise ConversionError(f"ElementGeometry.{f} has {len(getattr(msg, f))} values, expected {per * cnt}")
    if len(msg.face_vertex_offsets) != nf + 1:
        raise ConversionError("ElementGeometry.face_vertex_offsets must have face count + 1 entries")
    f64 = lambda f, shape=None: np.array(get(msg, f, shape), dtype=np.float64)  # noqa: E731
    g = CellGeometry(
        centres=f64("initial_positions", (-1, 3)),
        cell_vertex_offsets=np.array(get(msg, "cell_vertex_offsets")),
        vertex_positions=f64("vertex_positions", (-1, 3)),
        cell_face_offsets=np.array(get(msg, "cell_face_offsets")),
        face_vertex_offsets=np.array(get(msg, "face_vertex_offsets")),
        face_vertex_indices=np.array(get(msg, "face_vertex_indices")),
        face_normals=f64("face_normals", (-1, 3)),
        face_neighbors=np.array(get(msg, "face_neighbors")),
        face_springs=np.array(get(msg, "face_springs")),
        vertex_elements=np.array(get(msg, "vertex_elements", (-1, 4))),
        vertex_relative=f64("vertex_relative", (-1, 4, 3)),
        cell_volumes=f64("cell_volumes"),
        face_areas=np.zeros(nf),
        vertex_share_count=np.zeros(nv, np.int32),
    )
    springs = np.array(get(msg, "spring_elements", (-1, 2)), dtype=np.int64)
    return g, springs, f64("radii"), f64("masses"), np.array(get(msg, "object_ids"))
