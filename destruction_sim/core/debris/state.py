"""Struct of arrays for live debris particles, with amortised growth and compaction."""
from __future__ import annotations

import numpy as np

#: field name -> (per-particle shape, dtype)
FIELDS = {
    "positions": ((3,), np.float64),        # m, world
    "velocities": ((3,), np.float64),       # m/s, world
    "orientations": ((4,), np.float64),     # quaternion x y z w (drawing only)
    "angular_velocities": ((3,), np.float64),  # rad/s, world
    "sizes": ((), np.float64),              # m, debris size R of eq. (5)
    "masses": ((), np.float64),             # kg
    "drag_linear": ((), np.float64),        # 1/s, Stokes term 9 mu / (2 rho R^2)
    "drag_quadratic": ((), np.float64),     # 1/m, 3 rho_air C_d / (8 rho R)
    "source_elements": ((), np.int64),      # element the debris came from
    "ids": ((), np.int64),                  # unique, increasing in spawn order
    "sleeping": ((), np.uint8),             # 1 = at rest on a floor
    "rest_time": ((), np.float64),          # s, time spent slow and in floor contact
    "age": ((), np.float64),                # s since spawn
}


class DebrisState:
    """Live debris as contiguous arrays; ``n`` live entries at the front of each buffer.

    Access the live part through attributes (``state.positions`` is an (n, 3) view).
    """

    def __init__(self, capacity: int = 1024):
        self.n = 0
        self._cap = max(int(capacity), 16)
        self._buf = {k: np.zeros((self._cap,) + s, dtype=dt) for k, (s, dt) in FIELDS.items()}
        self._buf["orientations"][:, 3] = 1.0

    def __getattr__(self, name):
        buf = self.__dict__.get("_buf")
        if buf is not None and name in buf:
            return buf[name][: self.n]
        raise AttributeError(name)

    def buffers(self):
        """Full-capacity buffers (kernels take these plus ``n``)."""
        return self._buf

    def reserve(self, capacity: int):
        if capacity <= self._cap:
            return
        new_cap = max(int(capacity), 2 * self._cap)
        for k, a in self._buf.items():
            b = np.zeros((new_cap,) + a.shape[1:], dtype=a.dtype)
            b[: self.n] = a[: self.n]
            self._buf[k] = b
        self._cap = new_cap

    def append(self, **arrays):
        """Append k particles; every field must be given (shape (k, ...))."""
        k = len(arrays["positions"])
        if k == 0:
            return
        missing = set(FIELDS) - set(arrays)
        if missing:
            raise KeyError(f"missing debris fields: {sorted(missing)}")
        self.reserve(self.n + k)
        for name, a in arrays.items():
            self._buf[name][self.n:self.n + k] = a
        self.n += k

    def keep(self, mask):
        """Keep the live particles where mask is True (stable order)."""
        mask = np.asarray(mask, dtype=bool)
        idx = np.nonzero(mask)[0]
        m = len(idx)
        for a in self._buf.values():
            a[:m] = a[idx]
        self.n = m
