"""Input checks shared by the cores: one error per problem, naming the argument.

``array(name, x, shape, lo=None, lo_open=False, dtype=float)`` returns ``x`` as a
C-contiguous array of ``shape`` (-1 = any length, a scalar broadcasts when ``broadcast``)
or raises ``ValueError("name: ...")`` saying what is wrong: the shape it has, the first
entry that is not finite, or the first below ``lo`` (``lo_open``: must be > lo).
"""
from __future__ import annotations

import numpy as np

__all__ = ["array"]


def array(name: str, x, shape: tuple, lo: float | None = None, lo_open: bool = False, dtype=np.float64,
          broadcast: bool = False) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an array of numbers ({e})") from None
    if broadcast and a.ndim == 0:
        a = np.broadcast_to(a, tuple(s for s in shape))
    want = tuple(shape)
    if a.ndim != len(want) or any(w not in (-1, g) for w, g in zip(want, a.shape)):
        shown = "x".join("N" if w == -1 else str(w) for w in want) or "scalar"
        raise ValueError(f"{name}: shape {a.shape}, expected ({shown})")
    if np.issubdtype(a.dtype, np.floating):
        bad = ~np.isfinite(a)
        if bad.any():
            i = np.argwhere(bad)[0]
            raise ValueError(f"{name}: entry {tuple(int(v) for v in i)} is {a[tuple(i)]!r}, not finite")
    if lo is not None:
        below = (a <= lo) if lo_open else (a < lo)
        if below.any():
            i = np.argwhere(below)[0]
            raise ValueError(f"{name}: entry {tuple(int(v) for v in i)} = {a[tuple(i)]!r} must be "
                             f"{'>' if lo_open else '>='} {lo}")
    return np.ascontiguousarray(a)
