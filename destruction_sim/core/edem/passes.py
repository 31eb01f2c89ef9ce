"""The passes of a substep, each over all elements or springs in parallel (scheduler.py):
spring_pass (pore-spring rows, breaks), element_pass (forces, fracture test,
integration), fused_pass (the two in one sweep, chunk by chunk), large_pass (rigid
bodies). Each writes only its own rows and elements; see the package docstring for
the order of the sums that makes a run bit-identical for any thread count."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .activity import ask_wake
from .contacts import (LARGE_BOX, LARGE_SPHERE, _box_corner_floor, _box_corners_in_box, _contact_large,
                       _contact_sphere_box, _contact_spheres, _polygons_on_sphere)
from .intrinsics import _fetch_add, _gather_rows, _integrate4, _load_acquire, _prefetch, _spring_rows4, _store_release
from .laws import _cross, _disp2, _integrate1, _mix, _qintegrate, _qrot, _qrot_inv, _rotate, fracture_radius
from .materials import ETA_CN, ETA_CT, K_CN, C_B
from .neighbours import _cell_of, _pending_pairs
from .scheduler import (BALANCE_ELEMENTS, BALANCE_SPRING_BLOCKS, FUSE_ELEMENTS, PART_STRIDE, _chunk_ids_ok, _claim,
                        _share_sum, _shares)
from .springs import SPRING_LANES

# element_pass: software prefetch of the candidate row of the element this many elements
# ahead. Only ~1/4 of the elements of a standing wall have a candidate (counts > 0), so
# the rows (17 slots = 136 bytes apart) are read sparsely and the hardware prefetcher
# does not fetch them; once they no longer fit a cache, every row read would wait for
# memory.
CANDIDATE_PREFETCH_AHEAD = 8


@njit(cache=True, inline="always")
def _spring_blocks(s_lo, s_hi, st, rows, brk, mark):
    """spring_pass on the springs s_lo <= s < s_hi, SPRING_LANES at a time from s_lo (each
    spring's row, flag and figures are its own: the grouping does not change them).
    st: (pos, vel, quat, omega, obj, awake, sleep), sleep a constant of the caller's (True
    or False, so that the awake test is compiled in only where elements sleep); rows:
    bundles.SpringRows. With mark,
    brk[a] = brk[b] = 1 for the ends of every spring that breaks (fused_pass).
    Returns the number that break."""
    pos, vel, quat, omega, obj, awake, sleep = st
    ends, geom, obj_const, intact, sp_row, stretch, angle, broke = rows
    nb = 0
    for s0 in range(s_lo, s_hi, SPRING_LANES):
        nv = min(SPRING_LANES, s_hi - s0)
        any_intact = 0
        live = 0
        for k in range(nv):
            broke[s0 + k] = 0
            any_intact |= intact[s0 + k]
            if sleep and (awake[ends[s0 + k, 0]] == 1 or awake[ends[s0 + k, 1]] == 1):
                live = 1
        if sleep and live == 0:      # both ends of each asleep: the rows stay as they are
            continue
        if any_intact == 0:         # a block with no intact spring (broken parts): rows 0
            for k in range(nv):
                for c in range(8):
                    sp_row[s0 + k, c] = 0.0
            continue
        mask, d2, dot = _spring_rows4(pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, s0, nv)
        if mask == 0:
            continue
        for k in range(nv):
            if mask & (1 << k):
                s = s0 + k
                broke[s] = 1 if d2[k] > geom[s, 3] else 2
                nb += 1
                stretch[s] = np.sqrt(d2[k])
                angle[s] = 2.0 * np.arccos(min(dot[k], 1.0))
                if mark:
                    brk[ends[s, 0]] = 1
                    brk[ends[s, 1]] = 1
    return nb


@njit(cache=True, parallel=True)
def spring_pass(pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, stretch, angle, broke, awake,
                chunks, nth):
    """Per intact spring s = (a, b): co-rotated stretch, break test, force.

    dx = (x_b - x_a) - R_m d0, where d0 is the rest offset expressed in the pair's mean
    frame at creation and R_m the rotation of q_m = normalise(q_a + q_b) (q_b sign-aligned
    with q_a; applied as v + c (w p + u x p), p = u x v, c = 2 / |q_a + q_b|^2, without
    the square root). Force on a: F = k_p dx + eta_p D, on b: -F, both applied at the
    bond midpoint (torque 0.5 (x_b - x_a) x F on each), with D = (v_b - v_a) - w_m x (x_b - x_a)
    and w_m = (w_a + w_b) / 2: the spring conserves energy and the dashpot dissipates
    -eta_p |D|^2; linear and angular momentum are conserved exactly.
    Break: |dx| > break_strain * rest length (cause 1) or relative rotation angle
    2 acos|q_a . q_b| > break_angle (cause 2).
    Output, the spring's row sp_row[s] (S, 8), one 64-byte line when the array is 64-byte
    aligned: columns 0-2 the force on end a (N; end b gets its negative), 3 its share of
    W_I (J): laws.spring_energy_sample of its energy k_p/2 |dx|^2 now and the one column 7
    held on entry (the last substep's; negative: none, as springs.spring_rows allocates),
    4-6 the torque (N m), the same on both ends: (mid - x_a) x F = (mid - x_b) x (-F);
    7 the energy k_p/2 |dx|^2 now. The energies are written for every spring intact at
    the start of the step, including those that break now, and 0 for the others; force
    and torque are 0 for a spring not intact or breaking now.
    The element pass gathers each of an element's rows (spring_codes), so the writes
    here are contiguous (scattered writes to the b ends' CSR slots each wait for their
    cache line once the slots no longer fit a cache).
    Four springs at a time, one per vector lane (_spring_rows4, the vector twin of
    laws.spring_row1, bit for bit): a spring's chain (quaternions -> division ->
    rotation -> stretch) is latency-bound, and four chains side by side cost about
    what one does.
    Arrays C-contiguous: pos, vel, omega (n, 3), quat (n, 4), obj (n,) int32 and, from
    spring_constants, ends (S, 2) int32, geom (S, 4), obj_const (n_objects, 4); intact (S,)
    uint8, sp_row (S, 8). chunks = (sp_live, live). Sleeping (activity.py), when sp_live
    (one count per chunk of activity.SPRING_CHUNK springs) is not empty: only the chunks
    in live are computed (scheduler._live_list(sp_live): those whose count is not 0; the
    caller keeps it between substeps while the counts stay), and a block of SPRING_LANES
    springs none of which has an awake end (awake[e] == 1) keeps its rows; with sp_live
    empty, awake and live are not read. nth: the number of threads to share the springs among (the
    caller's numba.get_num_threads(); see "load balance" above: the results do not depend
    on it). Returns the number of springs that break."""
    if pos.shape[1] != 3 or vel.shape[1] != 3 or omega.shape[1] != 3 or quat.shape[1] != 4:
        raise ValueError("spring_pass: pos, vel, omega need 3 columns and quat 4")
    if geom.shape[1] != 4 or obj_const.shape[1] != 4 or sp_row.shape[1] != 8 or ends.shape[1] != 2:
        raise ValueError("spring_pass: geom and obj_const need 4 columns, sp_row 8 and ends 2")
    S = ends.shape[0]
    if geom.shape[0] != S or sp_row.shape[0] != S or intact.shape[0] != S:
        raise ValueError("spring_pass: ends, geom, sp_row and intact need one row per spring")
    if obj.shape[0] != pos.shape[0]:
        raise ValueError("spring_pass: obj needs one entry per element")
    if nth < 1:
        raise ValueError("spring_pass: nth (the number of threads) must be at least 1")
    nch = (S + BALANCE_SPRING_BLOCKS * SPRING_LANES - 1) // (BALANCE_SPRING_BLOCKS * SPRING_LANES)
    sp_live, live = chunks
    sleep = sp_live.shape[0] > 0
    if sleep and (sp_live.shape[0] != nch or awake.shape[0] != pos.shape[0] or not _chunk_ids_ok(live, nch)):
        raise ValueError("spring_pass: sp_live needs one count per chunk of springs, live chunk ids below that "
                         "count and awake one flag per element")
    nwork = live.shape[0] if sleep else nch
    ctr = _shares(nwork, nth)
    # two copies of the block loop, each with its sleep flag a constant: with nothing asleep
    # the awake loads are not compiled in (they cost the reference path ~3 %)
    st_sleep = (pos, vel, quat, omega, obj, awake, True)
    st_all = (pos, vel, quat, omega, obj, awake, False)
    rows = (ends, geom, obj_const, intact, sp_row, stretch, angle, broke)    # as bundles.SpringRows
    for t in prange(nth):
        nb_t = 0
        while True:
            k = _claim(ctr, t, nth, nwork)
            if k < 0:
                break
            ch = live[k] if sleep else k
            s_lo = ch * BALANCE_SPRING_BLOCKS * SPRING_LANES
            s_hi = min(s_lo + BALANCE_SPRING_BLOCKS * SPRING_LANES, S)
            if sleep:
                nb_t += _spring_blocks(s_lo, s_hi, st_sleep, rows, broke, False)
            else:
                nb_t += _spring_blocks(s_lo, s_hi, st_all, rows, broke, False)
        ctr[PART_STRIDE * t + 1] = nb_t
    return _share_sum(ctr, nth, 1)


# ------------------------------------------------------------------ element forces and integration
@njit(cache=True)
def _kinematic_element(i, kin, outs, half_skin2):
    """Element i of a kinematic EDEM object takes the pose of its body at the end of the
    substep (see element_pass). Returns 1 if it moved more than sqrt(half_skin2) from
    pos_ref (or not finite), else 0. Not inlined: numba's inliner let this function's
    locals clash with _element_chunk's (its writes were lost; test_edem_physics's
    kinematic tests show it), and kinematic elements are not a hot path."""
    kinematic, kin_body, kin_local, kin_next = kin
    pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac = outs
    moved = 0
    b = kin_body[i]
    bqx = kin_next[b, 3]
    bqy = kin_next[b, 4]
    bqz = kin_next[b, 5]
    bqw = kin_next[b, 6]
    rx, ry, rz = _qrot(bqx, bqy, bqz, bqw, kin_local[i, 0], kin_local[i, 1], kin_local[i, 2])
    bwx = kin_next[b, 10]
    bwy = kin_next[b, 11]
    bwz = kin_next[b, 12]
    ux, uy, uz = _cross(bwx, bwy, bwz, rx, ry, rz)
    pos_o[i, 0] = kin_next[b, 0] + rx
    pos_o[i, 1] = kin_next[b, 1] + ry
    pos_o[i, 2] = kin_next[b, 2] + rz
    d2 = _disp2(pos_o, pos_ref, i)
    disp2[i] = d2
    if not (d2 <= half_skin2):   # also catches NaN
        moved = 1
    vel_o[i, 0] = kin_next[b, 7] + ux
    vel_o[i, 1] = kin_next[b, 8] + uy
    vel_o[i, 2] = kin_next[b, 9] + uz
    omega_o[i, 0] = bwx
    omega_o[i, 1] = bwy
    omega_o[i, 2] = bwz
    quat_o[i, 0] = bqx
    quat_o[i, 1] = bqy
    quat_o[i, 2] = bqz
    quat_o[i, 3] = bqw
    return moved


@njit(cache=True)
def _wake_touched(i, si, elems, cand):
    """A kinematic element's forces are not computed, so it asks for the wake-up of each
    sleeping element it touches (from its candidate row), as an awake element's contact
    does (activity.py). Reads only when nothing sleeps."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    nbr_cnt, nbr_stride, nbr_idx = cand
    for q in range(si * nbr_stride, si * nbr_stride + nbr_cnt[i]):
        j = nbr_idx[q]
        if awake[j] == 1 or not active[j]:
            continue
        d2 = (pos[j, 0] - pos[i, 0]) ** 2 + (pos[j, 1] - pos[i, 1]) ** 2 + (pos[j, 2] - pos[i, 2]) ** 2
        rs = radius[i] + radius[j]
        if d2 < rs * rs:
            ask_wake(wake, pos.shape[0], j)


@njit(cache=True, inline="always")
def _candidate_contacts(i, si, ncand, elems, mat, cand, sleep):
    """The contact forces and torques on element i from the first ncand entries of its
    candidate row, summed in row order into two sums: (f1, t1) from elements of its own
    object, (f2, t2) from other objects (element_pass adds them at their places in the
    order of Sect. 4.1). si: i as a signed index. With sleep (a constant of the caller's),
    each element touched that is not awake is asked to wake."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    nbr_cnt, nbr_stride, nbr_idx = cand
    oi = obj[i]
    ri = radius[i]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    f1x = 0.0
    f1y = 0.0
    f1z = 0.0
    t1x = 0.0
    t1y = 0.0
    t1z = 0.0
    f2x = 0.0
    f2y = 0.0
    f2z = 0.0
    t2x = 0.0
    t2y = 0.0
    t2z = 0.0
    for q in range(si * nbr_stride, si * nbr_stride + ncand):
        j = nbr_idx[q]
        ddx = pos[j, 0] - xi
        ddy = pos[j, 1] - yi
        ddz = pos[j, 2] - zi
        rs = ri + radius[j]
        if ddx * ddx + ddy * ddy + ddz * ddz >= rs * rs or not active[j]:
            continue
        oj = obj[j]
        k = _mix(mat[oi, K_CN], mat[oj, K_CN])
        en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
        et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
        r = _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
        if not r[0]:
            continue
        if sleep and awake[j] != 1:
            ask_wake(wake, pos.shape[0], j)     # touched by an awake element: it wakes after the substep
        if oj == oi:
            f1x += r[1]
            f1y += r[2]
            f1z += r[3]
            t1x += r[4]
            t1y += r[5]
            t1z += r[6]
        else:
            f2x += r[1]
            f2y += r[2]
            f2z += r[3]
            t2x += r[4]
            t2y += r[5]
            t2z += r[6]
    return f1x, f1y, f1z, t1x, t1y, t1z, f2x, f2y, f2z, t2x, t2y, t2z


@njit(cache=True, inline="always")
def _integrate_chunk(c0, nk, fb, dt, lin_damp, half_skin2, elems, outs):
    """The step of the elements c0 <= i < c0 + nk whose row fb[i - c0] is flagged
    (column 7): four at a call of _integrate4, the chunk's last nk % 4 and any lane off
    the common quaternion path by the scalar code (bit for bit the same step). Returns
    how many moved more than sqrt(half_skin2)."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac = outs
    n_mv = 0
    kk = 0
    while kk + 4 <= nk:
        slow, mv = _integrate4(dt, lin_damp, half_skin2, fb, kk, c0 + kk, pos, vel, quat, omega, mass,
                               inertia, pos_ref, pos_o, vel_o, quat_o, omega_o, disp2)
        n_mv += mv
        if slow != 0:
            for ll in range(4):
                if slow & (1 << ll):
                    e = c0 + kk + ll
                    _rotate(e, quat, omega_o[e, 0], omega_o[e, 1], omega_o[e, 2], dt, quat_o)
        kk += 4
    for k in range(kk, nk):
        if fb[k, 7] != 0.0:
            n_mv += _integrate1(dt, lin_damp, half_skin2, fb, k, c0 + k, pos, vel, quat, omega, mass,
                                   inertia, pos_ref, pos_o, vel_o, quat_o, omega_o, disp2)
    return n_mv


@njit(cache=True, inline="always")
def _element_chunk(c0, nk, fb, loads, half_skin2, detect, flags, elems, kin, springs, cand, bodies, polys, outs,
                   brk):
    """element_pass on the elements c0 <= i < c0 + nk (see there), with fb (>= nk, 8)
    float64 scratch. flags = (pending, sleep), constants of the caller's, so that each
    caller compiles only its own path. With pending (fused_pass), the pairs of the
    springs that broke in this substep are not in the candidate rows yet: an element with
    brk[i] set (cleared here)
    puts the other end of each of its springs with sp_broke set, in CSR order, past the
    end of its row (slots counts[i] ... without counting them), as run_substeps's
    _row_append will after the pass: the same candidates in the same order, so the
    same sums. A row that would overflow gets what fits; run_substeps then rebuilds and
    does the pass again. The arrays come in the bundles of bundles.py (Loads, Elements,
    Kinematics, SpringSide, Candidates, Bodies, Polygons, ElementOut). Returns (nf,
    n_moved) of the chunk. The sums of one element stay in this loop body, in the order
    of element_pass's docstring, so that they read in that order. Without sleep the awake
    flags are not read (they are all 1 then: activity.py)."""
    pending, sleep = flags
    dt, gx, gy, gz, lin_damp, ext_force, mat = loads
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    kinematic = kin.kinematic
    sp_ptr, sp_code, sp_row, sp_broke, sp_other = springs
    nbr_cnt, nbr_stride, nbr_idx = cand
    large_idx, large_kind, large_half = bodies.large_idx, bodies.large_kind, bodies.large_half
    poly_n, poly_d, poly_ptr, poly_verts, poly_mat = polys
    pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac = outs
    n = pos.shape[0]
    B = large_idx.shape[0]
    nf = 0
    moved = 0
    for i in range(np.uint64(c0), np.uint64(c0 + nk)):
        si = np.int64(i)    # i for arithmetic (uint64 with int64 would give float64)
        kk = si - c0
        fb[kk, 7] = 0.0
        disp2[i] = 0.0
        frac[i] = 0
        bk = 0
        if pending:
            bk = brk[i]
            brk[i] = 0
        if not small[i]:
            continue  # large bodies: written by large_pass
        if not active[i] or (sleep and awake[i] != 1):
            # copied: a fractured element every substep, a sleeping one once (flag 2: it fell
            # asleep after the last substep; then both buffers hold it)
            if not active[i] or awake[i] == 2:
                for c in range(3):
                    pos_o[i, c] = pos[i, c]
                    vel_o[i, c] = vel[i, c]
                    omega_o[i, c] = omega[i, c]
                for c in range(4):
                    quat_o[i, c] = quat[i, c]
            continue
        if kinematic[i]:
            moved += _kinematic_element(i, kin, outs, half_skin2)
            if sleep:
                _wake_touched(i, si, elems, cand)
            continue
        oi = obj[i]
        m = mass[i]
        ri = radius[i]
        # 1. external force: gravity and any applied load (N)
        fx = m * gx + ext_force[i, 0]
        fy = m * gy + ext_force[i, 1]
        fz = m * gz + ext_force[i, 2]
        tx = 0.0
        ty = 0.0
        tz = 0.0
        # 2./4. contacts in the object and with other objects: one grid loop, two sums
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        _prefetch(nbr_idx, min(si + CANDIDATE_PREFETCH_AHEAD, n - 1) * nbr_stride)
        ncand = nbr_cnt[i]
        if bk:
            ncand = _pending_pairs(si, ncand, nbr_stride, nbr_idx, sp_ptr, sp_code, sp_broke, sp_other)
        (f1x, f1y, f1z, t1x, t1y, t1z,
         f2x, f2y, f2z, t2x, t2y, t2z) = _candidate_contacts(i, si, ncand, elems, mat, cand, sleep)
        fx += f1x
        fy += f1y
        fz += f1z
        tx += t1x
        ty += t1y
        tz += t1z
        # 3. pore springs, in CSR order (spring_pass and run_substeps leave zero force and
        # torque on every spring that is not intact, so no test is needed): the rows of
        # the element's springs, -F on end b, summed four columns at a time (_gather_rows,
        # the vector twin of laws.gather_rows1: the same sums, bit for bit)
        fx, fy, fz, w, tx, ty, tz = _gather_rows(sp_row, sp_code, sp_ptr[i], sp_ptr[si + 1],
                                                 fx, fy, fz, tx, ty, tz)
        w_out[i] = w
        if detect and edem[i] and w > 0.0:
            if fracture_radius(w, m, mat[oi, C_B]) < ri:
                frac[i] = 1
                nf += 1
        # 4. other objects: elements (summed above), then large bodies
        fx += f2x
        fy += f2y
        fz += f2z
        tx += t2x
        ty += t2y
        tz += t2z
        for bb in range(B):
            j = large_idx[bb]
            if not active[j]:
                continue
            bdx = pos[j, 0] - xi
            bdy = pos[j, 1] - yi
            bdz = pos[j, 2] - zi
            brs = ri + radius[j]        # a box's radius bounds it: nothing touches beyond
            if bdx * bdx + bdy * bdy + bdz * bdz >= brs * brs:
                continue
            r = _contact_large(i, j, bb, oi, obj[j], mat, large_kind, large_half, pos, vel, quat, omega,
                               radius)
            if r[0]:
                fx += r[1]
                fy += r[2]
                fz += r[3]
                tx += r[4]
                ty += r[5]
                tz += r[6]
        # 5. floor and wall polygons (static)
        fx, fy, fz, tx, ty, tz = _polygons_on_sphere(i, ri, pos, vel, omega, poly_n, poly_d, poly_ptr,
                                                     poly_verts, poly_mat, fx, fy, fz, tx, ty, tz)
        fb[kk, 0] = fx
        fb[kk, 1] = fy
        fb[kk, 2] = fz
        fb[kk, 3] = tx
        fb[kk, 4] = ty
        fb[kk, 5] = tz
        fb[kk, 7] = 1.0
    # integrate: four elements a call, the rest one by one
    moved += _integrate_chunk(c0, nk, fb, dt, lin_damp, half_skin2, elems, outs)
    return nf, moved


@njit(cache=True, parallel=True)
def element_pass(loads, elems, kin, springs, cand, bodies, polys, outs, half_skin2, detect, chunks, nth):
    """Forces on every small (EDEM) element, then semi-implicit Euler:
    v' = v + dt F/m, x' = x + dt v', w' = w + dt T/I, q' = exp(dt w'/2) q.
    Forces are summed in the order of Sect. 4.1: gravity, contacts within the object,
    pore springs, contacts with other objects (elements and large bodies), floor/wall
    polygons (the polygon's own k_n, eta_n, eta_t from poly_mat (P, 3)). Two elements joined
    by an intact pore spring have no contact: the candidate rows leave such pairs out (the
    pore spring, linear in tension and compression, already resists approach; the contact
    acts once the spring is broken and run_substeps has put the pair in the rows). Elements
    that are not small are copied. The arrays come in the bundles of bundles.py: loads
    (Loads), elems (Elements), kin (Kinematics), springs (SpringSide; its sp_broke and
    sp_other are not read here), cand (Candidates), bodies (Bodies), polys (Polygons),
    outs (ElementOut).
    Elements of kinematic EDEM objects take the pose of their body at the end of the
    substep, kin_next[kin_body[i]] (see kinematic_advance): x' = c' + R(q') kin_local[i],
    v' = v_b + w_b x R(q') kin_local[i], q' = q_b, w' = w_b; no force acts on them.
    disp2[i] = |x'_i - pos_ref_i|^2 (m^2) of every active small element, 0 for the others:
    run_substeps's candidate-list check of the next substep, done here to save a launch;
    n_moved = the number of them with disp2 > half_skin2 (m^2) or not finite, counted here
    to save a serial pass over the elements.

    Pore springs: for each CSR slot q of element i, the row of spring s = sp_code[q] >> 1
    (spring_codes; spring_pass's sp_row (S, 8), C-contiguous): force + or - (end a or b)
    columns 0-2, torque columns 4-6.
    Fracture energy, eq. (3)-(4), gathered with the spring forces: w_out[i] = W_I = the
    sum of the energy column sp_row[s, 3] over the element's springs intact at the start
    of the step (those breaking in this step count with their energy at break;
    spring_pass writes 0 for the others). With detect, an active EDEM
    element with R_max = (C_B / (W_I / m))^2 < r gets frac[i] = 1; returns how many.
    The caller then removes them and runs the pass again without detect (the outputs of
    this pass are discarded: it reads the start-of-step state only), so a fracturing
    element and its springs take no part in the step, as if tested before it.
    nth: the number of threads to share the elements among, as in spring_pass.
    chunks = (el_live, live). Sleeping (activity.py), when el_live is not empty (one count
    per chunk of BALANCE_ELEMENTS elements): only the chunks in live are run (their count
    is not 0: scheduler._live_list(el_live), kept by the caller while the counts stay), an
    element with awake[i] != 1 is not integrated (flag 2: copied once) and a contact with
    one asks for its wake-up (activity.ask_wake). With el_live empty, awake and live are
    not read.
    The integration runs after the forces of a chunk's elements, four elements at a time
    (_integrate4, vector lanes; the chunk's last nk % 4 and any lane off the common
    quaternion path by the scalar code, bit for bit the same step).
    Returns (nf, n_moved)."""
    if springs.sp_row.shape[1] != 8:
        raise ValueError("element_pass: sp_row needs 8 columns (spring_pass)")
    n = elems.pos.shape[0]
    if nth < 1:
        raise ValueError("element_pass: nth (the number of threads) must be at least 1")
    frac = outs.frac
    nch = (n + BALANCE_ELEMENTS - 1) // BALANCE_ELEMENTS
    el_live, live = chunks
    skip = el_live.shape[0] > 0
    if skip and (el_live.shape[0] != nch or not _chunk_ids_ok(live, nch)):
        raise ValueError("element_pass: el_live needs one count per chunk of BALANCE_ELEMENTS elements, "
                         "live chunk ids below that count")
    nwork = live.shape[0] if skip else nch
    ctr = _shares(nwork, nth)
    for t in prange(nth):
        nf_t = 0
        moved_t = 0
        fb = np.empty((BALANCE_ELEMENTS, 8))    # the chunk's forces and torques, column 7: integrate
        while True:
            k = _claim(ctr, t, nth, nwork)
            if k < 0:
                break
            ch = live[k] if skip else k
            c0 = ch * BALANCE_ELEMENTS
            nk = min(BALANCE_ELEMENTS, n - c0)
            # two copies of the chunk, each with its sleep flag a constant (see spring_pass)
            if skip:
                nf_c, mv_c = _element_chunk(c0, nk, fb, loads, half_skin2, detect, (False, True), elems, kin,
                                            springs, cand, bodies, polys, outs, frac)
            else:
                nf_c, mv_c = _element_chunk(c0, nk, fb, loads, half_skin2, detect, (False, False), elems, kin,
                                            springs, cand, bodies, polys, outs, frac)
            nf_t += nf_c
            moved_t += mv_c
        ctr[PART_STRIDE * t + 1] = nf_t
        ctr[PART_STRIDE * t + 2] = moved_t
    return _share_sum(ctr, nth, 1), _share_sum(ctr, nth, 2)


@njit(cache=True)
def fuse_plan(ends, n, fz_lo, fz_rng):
    """fused_pass's plan for springs ends (S, 2) int32 over n elements, in chunks of
    FUSE_ELEMENTS elements (nch = ceil(n / FUSE_ELEMENTS)): fz_lo (nch + 1,) int64,
    the springs whose end a lies in chunk c are fz_lo[c] <= s < fz_lo[c + 1]; fz_rng
    (nch, 2) int64, the first and last chunk d whose springs (by end a) have an end in
    chunk c (c itself included). True when the springs are in order of end a, which the
    plan needs (EdemSim's are: Delaunay edges, sorted); False otherwise, and then
    run_substeps is to be given no plan."""
    nch = (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS
    S = ends.shape[0]
    if fz_lo.shape[0] != nch + 1 or fz_rng.shape[0] != nch or fz_rng.shape[1] != 2:
        raise ValueError("fuse_plan: fz_lo needs ceil(n / FUSE_ELEMENTS) + 1 entries and fz_rng one row per chunk")
    for c in range(nch):
        fz_rng[c, 0] = c
        fz_rng[c, 1] = c
    prev = 0
    for s in range(S):
        a = ends[s, 0]
        b = ends[s, 1]
        if a < prev or a < 0 or b < 0 or a >= n or b >= n:
            return False
        prev = a
        ca = a // FUSE_ELEMENTS
        cb = b // FUSE_ELEMENTS
        fz_rng[cb, 0] = min(fz_rng[cb, 0], ca)
        fz_rng[cb, 1] = max(fz_rng[cb, 1], ca)
    s = 0
    for c in range(nch + 1):
        while s < S and ends[s, 0] < c * FUSE_ELEMENTS:
            s += 1
        fz_lo[c] = s
    return True


@njit(cache=True, parallel=True)
def fused_pass(loads, elems, kin, springs, rows, cand, bodies, polys, outs, half_skin2, detect, plan, nth):
    """spring_pass and element_pass in one sweep over the element chunks, so that each
    spring row is read back by the element pass while it is still in cache and each
    element's state is read by both while it is (at 1M elements the two passes each
    streamed the whole state and the rows through memory).
    Before the element part of chunk c, the spring part of every chunk d in
    fz_rng[c] (fuse_plan: the springs with end a in d, d's springs reaching c) has been
    done, by this thread or another: each spring part is claimed once (fz_state[d]) and
    published (fz_state[nch + d], release / acquire), a thread needing one claimed by
    another waits for it. No spring part waits for anything, so the sweep cannot lock
    up, whatever the number of threads that run it. The springs that break mark their
    ends in brk (n,) uint8, all 0 on entry and on return; the element part puts their
    pairs in its candidate rows for the substep (_element_chunk, pending): what
    run_substeps's _row_append does after the pass, for the substeps to come.
    fz_state (2 nch,) int64 scratch. Each row, sum and step is the one spring_pass and
    element_pass compute, in the same order: the results are theirs bit for bit, for any
    nth. Outputs as theirs; returns (nb, nf, n_moved). The arrays come in the bundles of
    bundles.py, as element_pass's and spring_pass's (rows: SpringRows; springs.sp_broke
    is rows.broke), and plan = (fz_lo, fz_rng, fz_state, brk)."""
    fz_lo, fz_rng, fz_state, brk = plan
    ends = rows.ends
    if rows.sp_row.shape[1] != 8:
        raise ValueError("fused_pass: sp_row needs 8 columns")
    n = elems.pos.shape[0]
    nch = fz_rng.shape[0]
    if nth < 1:
        raise ValueError("fused_pass: nth (the number of threads) must be at least 1")
    if (nch != (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS or fz_lo.shape[0] != nch + 1
            or fz_state.shape[0] != 2 * nch or brk.shape[0] != n or fz_lo[nch] != ends.shape[0]):
        raise ValueError("fused_pass: fz_lo, fz_rng (fuse_plan), fz_state and brk do not fit the elements and springs")
    st = (elems.pos, elems.vel, elems.quat, elems.omega, elems.obj, elems.awake, False)   # no sleeping here
    for c in range(2 * nch):
        fz_state[c] = 0
    ctr = _shares(nch, nth)
    for t in prange(nth):
        nb_t = 0
        nf_t = 0
        moved_t = 0
        fb = np.empty((FUSE_ELEMENTS, 8))
        while True:
            ch = _claim(ctr, t, nth, nch)
            if ch < 0:
                break
            for d in range(fz_rng[ch, 0], fz_rng[ch, 1] + 1):
                if _load_acquire(fz_state, nch + d) != 0:
                    continue
                if _fetch_add(fz_state, d, 1) == 0:
                    nb_t += _spring_blocks(fz_lo[d], fz_lo[d + 1], st, rows, brk, True)
                    _store_release(fz_state, nch + d, 1)
                else:
                    while _load_acquire(fz_state, nch + d) == 0:
                        pass
            c0 = ch * FUSE_ELEMENTS
            nf_c, mv_c = _element_chunk(c0, min(FUSE_ELEMENTS, n - c0), fb, loads, half_skin2, detect, (True, False),
                                        elems, kin, springs, cand, bodies, polys, outs, brk)
            nf_t += nf_c
            moved_t += mv_c
        ctr[PART_STRIDE * t + 1] = nb_t
        ctr[PART_STRIDE * t + 2] = nf_t
        ctr[PART_STRIDE * t + 4] = moved_t
    return _share_sum(ctr, nth, 1), _share_sum(ctr, nth, 2), _share_sum(ctr, nth, 4)


@njit(cache=True, inline="always")
def _large_from_elements(bb, j, elems, mat, grid, reach, bodies, f):
    """f = (fx, fy, fz, tx, ty, tz) on large body bb (element j) plus the reactions of the
    small elements touching it, found in the grid cells overlapping its bounding box
    (its radius + reach, m): the same contact functions as element_pass with the roles
    kept, so each reaction is the exact negative of the element's force."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    lo, h, dims, cell_start, cell_elems = grid
    large_kind, large_half = bodies.large_kind, bodies.large_half
    fx, fy, fz, tx, ty, tz = f
    oj = obj[j]
    ext = radius[j] + reach
    ax0, ay0, az0 = _cell_of(pos[j, 0] - ext, pos[j, 1] - ext, pos[j, 2] - ext, lo, h, dims)
    ax1, ay1, az1 = _cell_of(pos[j, 0] + ext, pos[j, 1] + ext, pos[j, 2] + ext, lo, h, dims)
    # cells are clamped: a body entirely outside the grid box must not see edge cells
    inside = True
    for a in range(3):
        if pos[j, a] + ext < lo[a] or pos[j, a] - ext > lo[a] + h * dims[a]:
            inside = False
    if inside:
        for z in range(az0, az1 + 1):
            for y in range(ay0, ay1 + 1):
                for x in range(ax0, ax1 + 1):
                    cell = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cell], cell_start[cell + 1]):
                        i = cell_elems[q]
                        if not active[i]:
                            continue    # fractured since the grid was built
                        r = _contact_large(i, j, bb, obj[i], oj, mat, large_kind, large_half, pos, vel, quat,
                                           omega, radius)
                        if r[0]:
                            if awake[i] != 1:
                                ask_wake(wake, pos.shape[0], i)     # touched by the body (the sweep should
                                                                    # have woken it)
                            fx -= r[1]
                            fy -= r[2]
                            fz -= r[3]
                            tx += r[7]
                            ty += r[8]
                            tz += r[9]
    return fx, fy, fz, tx, ty, tz


@njit(cache=True, inline="always")
def _large_from_large(bb, j, elems, mat, bodies, f):
    """f plus the contacts of large body bb (element j) with the other large bodies:
    sphere-sphere, sphere-box, box-box by corners in the other box (each pair evaluates
    the same calls from both sides, so the forces are equal and opposite)."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    large_idx, large_kind, large_half = bodies.large_idx, bodies.large_kind, bodies.large_half
    fx, fy, fz, tx, ty, tz = f
    oj = obj[j]
    B = large_idx.shape[0]
    for cc in range(B):
        i = large_idx[cc]
        if cc == bb or not active[i]:
            continue
        oi = obj[i]
        k = _mix(mat[oi, K_CN], mat[oj, K_CN])
        en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
        et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
        kb = large_kind[bb]
        kc = large_kind[cc]
        if kb == LARGE_SPHERE and kc == LARGE_SPHERE:
            r = _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
            if r[0]:
                fx -= r[1]
                fy -= r[2]
                fz -= r[3]
                tx += r[7]
                ty += r[8]
                tz += r[9]
        elif kb == LARGE_BOX and kc == LARGE_SPHERE:
            r = _contact_sphere_box(i, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                                    pos, vel, quat, omega, radius, k, en, et)
            if r[0]:
                fx -= r[1]
                fy -= r[2]
                fz -= r[3]
                tx += r[7]
                ty += r[8]
                tz += r[9]
        elif kb == LARGE_BOX and kc == LARGE_BOX:
            # corners of this box (j) in the other (i), and of the other in this one;
            # the other body evaluates the same two calls, so forces are equal and opposite
            r = _box_corners_in_box(j, i, large_half[bb], large_half[cc], pos, vel, quat, omega, k, en, et)
            fx += r[0]
            fy += r[1]
            fz += r[2]
            tx += r[3]
            ty += r[4]
            tz += r[5]
            r = _box_corners_in_box(i, j, large_half[cc], large_half[bb], pos, vel, quat, omega, k, en, et)
            fx -= r[0]
            fy -= r[1]
            fz -= r[2]
            tx += r[6]
            ty += r[7]
            tz += r[8]
        elif kb == LARGE_SPHERE and kc == LARGE_BOX:
            r = _contact_sphere_box(j, i, large_half[cc, 0], large_half[cc, 1], large_half[cc, 2],
                                    pos, vel, quat, omega, radius, k, en, et)
            if r[0]:
                fx += r[1]
                fy += r[2]
                fz += r[3]
                tx += r[4]
                ty += r[5]
                tz += r[6]
    return fx, fy, fz, tx, ty, tz


@njit(cache=True, inline="always")
def _large_from_polygons(bb, j, elems, bodies, polys, f):
    """f plus the contacts of large body bb (element j) with the static polygons (a sphere
    as a sphere, a box by its corners)."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    large_kind, large_half = bodies.large_kind, bodies.large_half
    poly_n, poly_d, poly_ptr, poly_verts, poly_mat = polys
    fx, fy, fz, tx, ty, tz = f
    if large_kind[bb] == LARGE_SPHERE:
        fx, fy, fz, tx, ty, tz = _polygons_on_sphere(j, radius[j], pos, vel, omega, poly_n, poly_d, poly_ptr,
                                                     poly_verts, poly_mat, fx, fy, fz, tx, ty, tz)
    else:
        r3 = _box_corner_floor(bb, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                               pos, vel, quat, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat)
        fx += r3[0]
        fy += r3[1]
        fz += r3[2]
        tx += r3[3]
        ty += r3[4]
        tz += r3[5]
    return fx, fy, fz, tx, ty, tz


@njit(cache=True, inline="always")
def _step_large(bb, j, dt, lin_damp, elems, bodies, f, outs):
    """Semi-implicit Euler step of large body bb (element j) under force and torque f,
    after the linear damping: a sphere's spin by its scalar inertia, a box's by Euler's
    equations in its body frame (explicit gyroscopic term), into outs."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    large_kind, large_inertia = bodies.large_kind, bodies.large_inertia
    pos_o, vel_o, quat_o, omega_o = outs
    fx, fy, fz, tx, ty, tz = f
    m = mass[j]
    fx -= lin_damp * m * vel[j, 0]
    fy -= lin_damp * m * vel[j, 1]
    fz -= lin_damp * m * vel[j, 2]
    vx = vel[j, 0] + dt * fx / m
    vy = vel[j, 1] + dt * fy / m
    vz = vel[j, 2] + dt * fz / m
    vel_o[j, 0] = vx
    vel_o[j, 1] = vy
    vel_o[j, 2] = vz
    pos_o[j, 0] = pos[j, 0] + dt * vx
    pos_o[j, 1] = pos[j, 1] + dt * vy
    pos_o[j, 2] = pos[j, 2] + dt * vz
    qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    wx, wy, wz = omega[j, 0], omega[j, 1], omega[j, 2]
    if large_kind[bb] == LARGE_SPHERE:
        ii = dt / inertia[j]
        wx += tx * ii
        wy += ty * ii
        wz += tz * ii
    else:
        # body frame: w_b' = w_b + dt I^-1 (t_b - w_b x I w_b)
        bx, by, bz = _qrot_inv(qx, qy, qz, qw, wx, wy, wz)
        sx, sy, sz = _qrot_inv(qx, qy, qz, qw, tx, ty, tz)
        I0, I1, I2 = large_inertia[bb, 0], large_inertia[bb, 1], large_inertia[bb, 2]
        gx2, gy2, gz2 = _cross(bx, by, bz, I0 * bx, I1 * by, I2 * bz)
        bx += dt * (sx - gx2) / I0
        by += dt * (sy - gy2) / I1
        bz += dt * (sz - gz2) / I2
        wx, wy, wz = _qrot(qx, qy, qz, qw, bx, by, bz)
    omega_o[j, 0] = wx
    omega_o[j, 1] = wy
    omega_o[j, 2] = wz
    q0, q1, q2, q3 = _qintegrate(qx, qy, qz, qw, wx, wy, wz, dt)
    quat_o[j, 0] = q0
    quat_o[j, 1] = q1
    quat_o[j, 2] = q2
    quat_o[j, 3] = q3


@njit(cache=True)
def large_pass(loads, elems, kinematic, grid, reach, bodies, polys, outs):
    """Large (rigid) bodies: gravity, then the contacts with small elements
    (_large_from_elements, within reach = largest element radius + skin, m, of the
    grid), with other large bodies and with the polygons, then the step (_step_large).
    Kinematic bodies ignore forces and move with their set velocities. Bundles as in
    element_pass; grid = (lo, h, dims, cell_start, cell_elems) of the current
    positions; outs = (pos_o, vel_o, quat_o, omega_o)."""
    dt, gx, gy, gz, lin_damp, ext_force, mat = loads
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake = elems
    pos_o, vel_o, quat_o, omega_o = outs
    large_idx = bodies.large_idx
    B = large_idx.shape[0]
    for bb in range(B):
        j = large_idx[bb]
        if not active[j]:
            for c in range(3):
                pos_o[j, c] = pos[j, c]
                vel_o[j, c] = vel[j, c]
                omega_o[j, c] = omega[j, c]
            for c in range(4):
                quat_o[j, c] = quat[j, c]
            continue
        if kinematic[j]:
            for c in range(3):
                vel_o[j, c] = vel[j, c]
                omega_o[j, c] = omega[j, c]
                pos_o[j, c] = pos[j, c] + dt * vel[j, c]
            q0, q1, q2, q3 = _qintegrate(quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3],
                                         omega[j, 0], omega[j, 1], omega[j, 2], dt)
            quat_o[j, 0] = q0
            quat_o[j, 1] = q1
            quat_o[j, 2] = q2
            quat_o[j, 3] = q3
            continue
        m = mass[j]
        f = (m * gx, m * gy, m * gz, 0.0, 0.0, 0.0)
        f = _large_from_elements(bb, j, elems, mat, grid, reach, bodies, f)
        f = _large_from_large(bb, j, elems, mat, bodies, f)
        f = _large_from_polygons(bb, j, elems, bodies, polys, f)
        _step_large(bb, j, dt, lin_damp, elems, bodies, f, outs)
