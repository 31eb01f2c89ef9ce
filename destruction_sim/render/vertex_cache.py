"""Eq. (8) vertex positions kept on the GPU between frames; only the vertices whose elements moved
are transformed again.

Contract
--------
``VertexCache(renderer)`` owns a buffer of (V, 4) float32 (xyz, owner active) for the cached
cells' draw. The vertices are computed on the CPU (``eq8_cpu.eq8_runs``: the float32 arithmetic of
shaders/eq8.glsl in its order, which marks it ``precise``, so they equal the mesh shader's and the
transform feedback's bit for bit) and only the redone runs are uploaded. llvmpipe runs vertex
shaders on one thread: the transform feedback of wall_ball's 41 k vertices took ~6.5 ms, the loop
~1.6 ms.
``update(positions, orientations, active, f_px, eye, fwd, tol_px)`` (poses already in the pose
texture) marks an element *moved* when its centre moved, or its rotation swept a point at its
radius, by more than ``tol_px`` pixels at its depth since the pose its vertices were last
computed with, or its active flag changed; a vertex is redone when any element of its slots
moved or its weights changed (``weights_changed``). Copies of one geometric vertex share their
slots, so they are redone together and stay bit-identical while their weights agree; a kept
vertex is off its exact eq. (8) position by less than ``tol_px`` pixels per slot element.
Returns the number of vertices transformed (``last_runs``: the transform calls).
"""
from __future__ import annotations

import numpy as np

__all__ = ["VertexCache", "moved_elements", "dirty_vertices"]

MAX_RUNS = 256   # more separate runs than this: one transform of every vertex instead
ALL_MOVED = 0.5  # more of the elements moved than this: every vertex redone, without looking for runs
                 # (most vertices would be redone anyway, and one upload replaces many)


def moved_elements(p, q, act, p_ref, q_ref, act_ref, radii, tol_world) -> np.ndarray:
    """(N,) bool: displacement + radius x rotation angle since the reference > tol_world, or the
    active flag changed."""
    dp = np.linalg.norm(p - p_ref, axis=1)
    dot = np.abs(np.einsum("ij,ij->i", q, q_ref))
    ang = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    return (dp + radii * ang > tol_world) | (act != act_ref)


def dirty_vertices(moved, vertex_elements, weights_changed) -> np.ndarray:
    """Sorted vertex ids with a moved element in one of their slots, or changed weights."""
    ve = np.asarray(vertex_elements, dtype=np.int64)
    used = ve != 0xFFFFFFFF
    hit = np.any(np.where(used, moved[np.where(used, ve, 0)], False), axis=1)
    hit[np.asarray(weights_changed, dtype=np.int64)] = True
    return np.nonzero(hit)[0]


def runs(ids: np.ndarray):
    """(start, count) of each maximal run of consecutive ids."""
    if len(ids) == 0:
        return []
    brk = np.nonzero(np.diff(ids) != 1)[0] + 1
    starts = np.concatenate([[0], brk])
    ends = np.concatenate([brk, [len(ids)]])
    return [(int(ids[a]), int(b - a)) for a, b in zip(starts, ends)]


class VertexCache:
    def __init__(self, renderer):
        self.r = renderer
        self.buffer = renderer.ctx.buffer(reserve=renderer._nv * 16)
        self.cpu = np.zeros((renderer._nv, 4), np.float32)        # what the buffer holds
        self._rel = np.ascontiguousarray(renderer._vertex_relative, dtype=np.float32)
        self.p_ref = None
        self.pending = np.zeros(0, dtype=np.int64)     # vertices whose weights changed
        self.last_transformed = 0
        self.last_runs = 0

    def weights_changed(self, verts) -> None:
        self.pending = np.union1d(self.pending, np.asarray(verts, dtype=np.int64))

    def update(self, positions, orientations, active, f_px, eye, fwd, tol_px) -> int:
        r = self.r
        n, nv = r._n, r._nv
        p = np.asarray(positions, np.float64).reshape(n, 3)
        q = np.asarray(orientations, np.float64).reshape(n, 4)
        act = np.ones(n, bool) if active is None else np.asarray(active, bool).reshape(n)
        if self.p_ref is None:
            todo = [(0, nv)]
            moved = np.ones(n, bool)
        else:
            depth = np.maximum((p - eye) @ fwd, 1e-3)
            moved = moved_elements(p, q, act, self.p_ref, self.q_ref, self.act_ref, r._radii, tol_px * depth / f_px)
            if moved.mean() > ALL_MOVED:
                todo, moved = [(0, nv)], np.ones(n, bool)
            else:
                todo = self._dirty_runs(moved)
                if todo is None:
                    todo, moved = [(0, nv)], np.ones(n, bool)
        if self.p_ref is None:
            self.p_ref, self.q_ref, self.act_ref = p.copy(), q.copy(), act.copy()
        else:
            self.p_ref[moved], self.q_ref[moved], self.act_ref[moved] = p[moved], q[moved], act[moved]
        self.pending = np.zeros(0, dtype=np.int64)
        if todo:
            from .eq8_cpu import eq8_runs  # deferred: numba takes ~1 s to load; viz_node imports the renderer, never draws
            # float32 as the pose texture holds them (renderer._upload_poses)
            p32 = np.ascontiguousarray(p, dtype=np.float32)
            q32 = np.ascontiguousarray(q, dtype=np.float32)
            a32 = act.astype(np.float32)
            starts = np.array([a for a, _ in todo], np.int64)
            counts = np.array([c for _, c in todo], np.int64)
            eq8_runs(starts, counts, r._vertex_elements, r._owner_slot, self._rel, r._weights, p32, q32, a32,
                     self.cpu)
            for start, count in todo:
                self.buffer.write(self.cpu[start:start + count].tobytes(), offset=start * 16)
        self.last_transformed = int(sum(c for _, c in todo))
        self.last_runs = len(todo)
        return self.last_transformed

    def _dirty_runs(self, moved):
        """runs(dirty_vertices(...)) in one compiled pass, or None past MAX_RUNS runs (the numpy
        pair took ~1.5 ms of a wall_ball frame, more than redoing every vertex)."""
        from .eq8_cpu import dirty_runs  # deferred: numba, as eq8_runs
        pend = np.zeros(self.r._nv, bool)
        pend[self.pending] = True
        starts, counts = np.empty(MAX_RUNS, np.int64), np.empty(MAX_RUNS, np.int64)
        k = dirty_runs(moved, self.r._vertex_elements, pend, starts, counts)
        return None if k < 0 else list(zip(starts[:k].tolist(), counts[:k].tolist()))

    def release(self) -> None:
        self.buffer.release()
