"""Eq. (8) on the CPU for the vertex cache: the arithmetic of shaders/eq8.glsl in float32, in its
order, so the vertices are the shader's bit for bit (tested against the transform feedback).

Why: llvmpipe runs vertex shaders (and so the transform feedback) on the calling thread, ~6.5 ms
for wall_ball's 41 k vertices; this loop takes a fraction of that.
"""
from __future__ import annotations

import numpy as np
from numba import njit

NO_ELEMENT = np.uint32(0xFFFFFFFF)


@njit(cache=True, nogil=True)
def eq8_runs(starts, counts, elems, owner_slot, rel, weights, pos, quat, active, out):
    """out[v] = (eq. (8) position of v, owner active) for v in each run [start, start + count).
    elems (V, 4) uint32, owner_slot (V,), rel (V, 4, 3) float32, weights (V, 4) uint8 (0/1),
    pos (N, 3) / quat (N, 4) / active (N,) float32 as in the pose texture, out (V, 4) float32."""
    two = np.float32(2.0)
    for r in range(len(starts)):
        for v in range(starts[r], starts[r] + counts[r]):
            os_ = owner_slot[v]
            owner = elems[v, os_]
            ax = np.float32(0.0)
            ay = np.float32(0.0)
            az = np.float32(0.0)
            ws = np.float32(0.0)
            for k in range(4):
                e = elems[v, k]
                if e == NO_ELEMENT or weights[v, k] == 0:
                    continue
                if k != os_ and active[e] < np.float32(0.5):
                    continue
                qx, qy, qz, qw = quat[e, 0], quat[e, 1], quat[e, 2], quat[e, 3]
                vx, vy, vz = rel[v, k, 0], rel[v, k, 1], rel[v, k, 2]
                # qrot: t = 2 cross(q.xyz, v); v + q.w t + cross(q.xyz, t)
                tx = two * (qy * vz - qz * vy)
                ty = two * (qz * vx - qx * vz)
                tz = two * (qx * vy - qy * vx)
                rx = vx + qw * tx + (qy * tz - qz * ty)
                ry = vy + qw * ty + (qz * tx - qx * tz)
                rz = vz + qw * tz + (qx * ty - qy * tx)
                ax += pos[e, 0] + rx
                ay += pos[e, 1] + ry
                az += pos[e, 2] + rz
                ws += np.float32(1.0)
            d = max(ws, np.float32(1.0))
            out[v, 0] = ax / d
            out[v, 1] = ay / d
            out[v, 2] = az / d
            out[v, 3] = active[owner]


@njit(cache=True, nogil=True)
def dirty_runs(moved, elems, pending, starts, counts):
    """The runs of consecutive vertices to redo: a vertex with a moved element in one of its slots
    (``vertex_cache.dirty_vertices``, whose runs this equals) or ``pending`` (weights changed).
    moved (N,) bool, elems (V, 4) uint32, pending (V,) bool; writes starts / counts (int64, their
    length the capacity) and returns the number of runs, or -1 when there are more than that."""
    nr = 0
    open_run = False
    for v in range(elems.shape[0]):
        hit = pending[v]
        k = 0
        while not hit and k < 4:
            e = elems[v, k]
            hit = e != NO_ELEMENT and moved[e]
            k += 1
        if not hit:
            open_run = False
        elif open_run:
            counts[nr - 1] += 1
        else:
            if nr == len(starts):
                return -1
            starts[nr] = v
            counts[nr] = 1
            nr += 1
            open_run = True
    return nr
