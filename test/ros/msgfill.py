"""Deterministic, seeded filling of any rosidl message with values in range for each field.

``fill(cls, seed, n)`` returns a message of type ``cls`` whose every field (nested
messages, fixed arrays, sequences, strings) holds pseudo-random values derived from
``seed``: two processes calling it with the same arguments build equal messages, so a
receiver can check that every field crossed the process boundary intact.
Sequences get ``n`` items per "item" of the message's documented layout (``LAYOUTS``),
or ``n`` items when the type has no layout entry.
"""
from __future__ import annotations

import array
import importlib
import random

import numpy as np

# values per item for the flat arrays of our messages (see msg_defs/msg/*.msg)
LAYOUTS = {
    "ElementStates": {"positions": 3, "orientations": 4, "linear_velocities": 3, "angular_velocities": 3},
    "SpringBreaks": {"positions": 3},
    "ElementFractures": {"positions": 3, "velocities": 3, "orientations": 4},
    "DebrisStates": {"positions": 3, "velocities": 3, "orientations": 4},
    "DustSources": {"positions": 3, "velocities": 3},
}
_CODES = {"float": "f", "double": "d", "int8": "b", "uint8": "B", "octet": "B", "int16": "h",
          "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q"}
_NP = {"f": np.float32, "d": np.float64, "b": np.int8, "B": np.uint8, "h": np.int16, "H": np.uint16,
       "i": np.int32, "I": np.uint32, "q": np.int64, "Q": np.uint64}


def msg_class(name: str):
    """pkg/msg/Type or pkg/Type -> class."""
    parts = name.split("/")
    pkg, kind, typ = (parts[0], "msg", parts[1]) if len(parts) == 2 else parts
    return getattr(importlib.import_module(f"{pkg}.{kind}"), typ)


def _scalar(t: str, rng: random.Random):
    if t == "float":   # representable in float32, so it survives the wire exactly
        return float(np.float32(rng.uniform(-1e3, 1e3)))
    if t == "double":
        return rng.uniform(-1e3, 1e3)
    if t == "boolean":
        return rng.random() < 0.5
    if t == "string":
        return "".join(rng.choice("abcdefghij/_") for _ in range(rng.randint(0, 12)))
    if t in ("octet", "byte"):
        return bytes([rng.randint(0, 255)])
    if t == "char":
        return chr(rng.randint(32, 126))
    if t.startswith("uint"):
        return rng.randint(0, 2 ** int(t[4:]) - 1)
    if t.startswith("int"):
        b = int(t[3:])
        return rng.randint(-2 ** (b - 1), 2 ** (b - 1) - 1)
    return None


def _array(t: str, count: int, seed: int):
    code = _CODES[t]
    g = np.random.default_rng(seed)
    dt = _NP[code]
    if code in "fd":
        a = g.uniform(-1e3, 1e3, count).astype(dt)
    else:
        info = np.iinfo(dt)
        a = g.integers(info.min, info.max, count, dtype=dt, endpoint=True)
    return a


def fill(cls, seed: int = 0, n: int = 5):
    rng = random.Random(seed)
    msg = cls()
    layout = LAYOUTS.get(cls.__name__, {})
    for field, t in cls.get_fields_and_field_types().items():
        fseed = rng.randint(0, 2 ** 31)
        if t.startswith("sequence<"):
            elem = t[len("sequence<"):-1].split(",")[0]
            count = n * layout.get(field, 1)
            if elem in _CODES:
                buf = array.array(_CODES[elem])
                buf.frombytes(_array(elem, count, fseed).tobytes())
                setattr(msg, field, buf)
            elif "/" in elem:
                sub = msg_class(elem)
                setattr(msg, field, [fill(sub, fseed + i, 2) for i in range(min(count, 4))])
            else:
                r = random.Random(fseed)
                setattr(msg, field, [_scalar(elem, r) for _ in range(min(count, 6))])
        elif "[" in t and t.endswith("]"):
            elem, size = t[:-1].split("[")
            if elem in _CODES:
                setattr(msg, field, _array(elem, int(size), fseed))
            else:
                r = random.Random(fseed)
                setattr(msg, field, [_scalar(elem, r) for _ in range(int(size))])
        elif "/" in t:
            setattr(msg, field, fill(msg_class(t), fseed, 2))
        else:
            v = _scalar(t, random.Random(fseed))
            if field == "count":
                v = n
            setattr(msg, field, v)
    return msg
