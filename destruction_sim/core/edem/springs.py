"""The pore springs' tables for the passes: per-spring geometry and int32 ends, the
per-object spring constants, the element side's int32 spring codes, and the 64-byte
aligned rows the spring pass writes."""

from __future__ import annotations

import numpy as np
from numba import njit

from .materials import BREAK_STRAIN, COS_HALF_BREAK, ETA_P, K_P

# spring_codes: the largest int32 code 2 s + end; the element pass's index holds 2**30 springs
MAX_SPRING_CODE = 2 ** 31 - 1


# ------------------------------------------------------------------ pore springs
@njit(cache=True)
def spring_constants(pairs, obj, mat, rest, rest_len, geom, ends, obj_const):
    """The spring pass's inputs, made once per call of run_substeps (or kept by the caller)
    instead of a material lookup per spring and substep: geom (S, 4) per spring the rest
    offset (rest, m) and (break_strain * rest length)^2 (m^2); ends (S, 2) int32 the
    pairs (4 bytes an index: the pass reads them every substep); obj_const (n_objects, 4)
    per object k_p (N/m), eta_p (N s/m), cos(break_angle / 2) and 0."""
    S = pairs.shape[0]
    if (rest.shape[0] != S or rest_len.shape[0] != S or geom.shape[0] != S or ends.shape[0] != S
            or geom.shape[1] != 4 or ends.shape[1] != 2 or obj_const.shape[0] != mat.shape[0]
            or obj_const.shape[1] != 4):
        raise ValueError("spring_constants: rest, rest_len, geom (S, 4) and ends (S, 2) need one row per "
                         "spring and obj_const (n_objects, 4) one per object")
    if obj.shape[0] > 2 ** 31 - 1:
        raise ValueError("spring_constants: more than 2**31 - 1 elements: int32 spring ends cannot index them")
    for s in range(S):
        o = obj[pairs[s, 0]]
        lim = mat[o, BREAK_STRAIN] * rest_len[s]
        geom[s, 0] = rest[s, 0]
        geom[s, 1] = rest[s, 1]
        geom[s, 2] = rest[s, 2]
        geom[s, 3] = lim * lim
        ends[s, 0] = pairs[s, 0]
        ends[s, 1] = pairs[s, 1]
    for o in range(mat.shape[0]):
        obj_const[o, 0] = mat[o, K_P]
        obj_const[o, 1] = mat[o, ETA_P]
        obj_const[o, 2] = mat[o, COS_HALF_BREAK]
        obj_const[o, 3] = 0.0


# spring_pass: springs per block, one per lane of _spring_rows4's <4 x double> (fixed by
# that intrinsic: not a tuning knob)
SPRING_LANES = 4


@njit(cache=True)
def spring_codes(sp_idx, sp_sign, sp_code):
    """sp_code (2 S,) int32: for CSR slot q, 2 s + (1 if the slot's element is end b of
    spring s = sp_idx[q], 0 if end a): the element pass reads the spring's row and the
    sign of its force from one 4-byte index (int32: read every substep, memory traffic at
    1M elements). Raises ValueError when a code would not fit (more than 2**30 springs)."""
    if sp_idx.shape[0] != sp_code.shape[0] or sp_sign.shape[0] != sp_code.shape[0]:
        raise ValueError("spring_codes: sp_idx, sp_sign and sp_code need one entry per CSR slot")
    if sp_idx.shape[0] > 0 and 2 * sp_idx.max() + 1 > MAX_SPRING_CODE:
        raise ValueError("spring_codes: more than 2**30 pore springs: the int32 spring codes cannot index them")
    for q in range(sp_idx.shape[0]):
        sp_code[q] = 2 * sp_idx[q] + (1 if sp_sign[q] < 0 else 0)


def aligned_rows(n_rows, width=8, align=64):
    """np.zeros((n_rows, width)) float64 whose data starts on an ``align``-byte boundary,
    so that rows of 64 bytes are one cache line each (spring_pass's sp_row)."""
    pad = align // 8
    buf = np.zeros(n_rows * width + pad)
    off = (-buf.ctypes.data % align) // 8
    return buf[off:off + n_rows * width].reshape(n_rows, width)


def spring_rows(n_springs):
    """spring_pass's rows for ``n_springs`` springs: aligned_rows with column 7 (the energy
    of the last substep) at -1, "no sample yet", so that a spring's first W_I share is its
    energy then (laws.spring_energy_sample)."""
    rows = aligned_rows(n_springs)
    rows[:, 7] = -1.0
    return rows
