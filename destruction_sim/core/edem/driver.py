"""The substep driver: ``run_substeps`` runs the passes of each substep, keeps the
candidate lists from call to call and records the events (spring breaks, element
fractures).

Per substep: spring_pass (forces, energies, breaks) -> record and apply the breaks ->
candidate-list update (local_refresh or nbr_build) -> element_pass (forces, fracture
test, integration; again without the test if elements fractured) -> large_pass. When
the candidate rows need no update first, fused_pass does spring_pass and element_pass
in one sweep (from scheduler.FUSE_MIN_ELEMENTS elements; EdemSim decides), with the
same results bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .laws import _disp2, _qintegrate, fracture_radius
from .materials import C_B, K_P, R_DUST
from .neighbours import (REFRESH_FRACTION, _grid, _row_append, grid_build_list, local_refresh_moved, moved_elements,
                         nbr_build, verify_candidates)
from .bundles import ActSprings, Bonds, Candidates, ElementOut, Elements, Grid, Kinematics, SpringRows, SpringSide
from .passes import element_pass, fused_pass, large_pass, spring_pass
from .activity import (S_ALL_AWAKE, S_BODY_GRIDS, S_NEAR_GRIDS, S_NJUST, S_SLEEPS, S_WAKE_CONTACT, S_WAKEUPS,
                       SLEEP_CHECK_STEPS, apply_wakes, ask_wake, check_boundary, near_elements, none_asleep,
                       settle_copies, sleep_check, sweep_wake, wake_near_breaks, wake_size)
from .scheduler import FUSE_ELEMENTS, _live_list


# ------------------------------------------------------------------ driver
@njit(cache=True)
def kinematic_advance(dt, kin_pose, kin_next):
    """Pose of each kinematic EDEM body (K, 13: centre, quaternion x y z w, velocity,
    angular velocity) one substep on with its set velocities: c' = c + dt v,
    q' = exp(dt w / 2) q; velocities unchanged."""
    for b in range(kin_pose.shape[0]):
        for c in range(3):
            kin_next[b, c] = kin_pose[b, c] + dt * kin_pose[b, 7 + c]
        q0, q1, q2, q3 = _qintegrate(kin_pose[b, 3], kin_pose[b, 4], kin_pose[b, 5], kin_pose[b, 6],
                                     kin_pose[b, 10], kin_pose[b, 11], kin_pose[b, 12], dt)
        kin_next[b, 3] = q0
        kin_next[b, 4] = q1
        kin_next[b, 5] = q2
        kin_next[b, 6] = q3
        for c in range(6):
            kin_next[b, 7 + c] = kin_pose[b, 7 + c]


@njit(cache=True)
def _grow2(a, n):
    b = np.empty((max(n, 2 * a.shape[0]), a.shape[1]), a.dtype)
    b[:a.shape[0]] = a
    return b


@njit(cache=True)
def run_substeps(nsteps, step0, loads, opts, state, springs, bodies, polys, lists, events, act):
    """Run up to nsteps substeps from substep number step0. The arrays come in the
    bundles of bundles.py: loads (Loads), opts (DriverOptions), state (DriverState), springs
    (DriverSprings), bodies (Bodies), polys (Polygons), lists (DriverLists), events
    (DriverEvents); each field is described below by its name. marks: (C, n) uint8 scratch, all 0 (see nbr_build).
    sp_broke: uint8 scratch of n_springs entries padded with zeros to a multiple of 8.
    sp_row (S, 8): spring_pass's rows, best 64-byte aligned (springs.spring_rows; the
    energy of spring s at its last step is sp_row[s, 7], its share of W_I sp_row[s, 3]).
    sp_geom (S, 4), sp_ends (S, 2) int32 and obj_const (n_objects, 4) =
    spring_constants(pairs, obj, mat, rest, rest_len) and sp_code (2 S,) int32 =
    spring_codes(sp_idx, sp_sign), made by the caller and kept between calls while
    those inputs stay the same: built here in every call they cost ~50 ms and ~225 MB
    of fresh pages at 1M elements, about one substep. So are fz_lo and fz_rng
    (fuse_plan of sp_ends), or two empty arrays (shape (0,) and (0, 2)) when fuse_plan
    says False or to run without fused_pass.
    A substep runs fused_pass (spring and element pass in one sweep) when the candidate
    rows need no refresh or rebuild before the element pass, which is most substeps of
    a settled or slowly moving scene; else spring_pass, the updates, element_pass. The
    results are the same bit for bit either way.
    Events are appended to growable buffers:
    ev_b_int (K,4) int64: spring, a, b, cause; ev_b_real (K,8): time, mid x y z, stretch,
    rotation, energy, unused; ev_f_int (L,1): element; ev_f_real (L,16): time, W_I,
    W_I/m, R_max, mass, x y z, vx vy vz, qx qy qz qw, r_dust, gs_m.
    Contact candidates: the uniform grid (cell >= element diameter + skin, 27-cell search)
    builds a candidate list of pairs closer than r_i + r_j + skin. The lists persist from
    call to call (below); they are built when there are none yet. When elements have moved
    more than skin/2 since their last build, their rows are refreshed (local_refresh) if they are at most 1/8 of the elements, else all rows are
    rebuilt; either way no contact is missed. The large-body pass searches the current grid
    with the body's radius + largest element radius + skin (an element moves less than
    skin from where the grid binned it).
    verify_lists (bool, for tests): count, every substep, by brute force, the pairs in
    contact missing from the lists (O(n^2)).
    The lists between calls (the caller keeps these arrays; all zeros: no lists yet):
    lists_i int64 (6,): valid, row width, grid dims, 1 when the grid bins only the elements
    near activity (below); lists_f (12,): grid lo (m), cell size (m), the skin and h_min
    they were built with, the box a near grid covers (lo, hi); counts (n,) int64 and nbr_idx (the rows;
    replaced by a larger array when they widen, returned), pos_ref (n, 3) and disp2 (n,)
    (where each row was built, and the displacement since), use (n,) uint8 (the elements
    listed), intact_ref (S,) uint8 (the springs intact when the call ended), and the grid
    cell_start (returned: it may grow), cell_elems, elem_cell (n,) int64. A call starts from
    them after checking what the caller may have changed since: elements listed that were
    not, or a spring made intact again, or another skin: rebuilt; springs broken since:
    their pairs appended; elements moved: disp2 from the current positions, so the usual
    refresh rules apply (radii are taken as unchanged, as EdemSim keeps them). So one
    substep per call costs what a substep in a long call costs (a full build is ~2x a
    substep).
    Kinematic EDEM bodies: kin_pose (K, 13) is advanced in place by their set velocities.
    nth: the number of threads of the spring and element passes (numba.get_num_threads()).
    act (Activity): sleeping elements (activity.py). With act.settle > 0, after each
    substep: the copies of the elements that fell asleep settle, the neighbours of broken
    springs and the elements touched while asleep wake, the half-asleep springs are
    checked; every SLEEP_CHECK_STEPS substeps the large bodies' sweeps wake what they may
    reach and the quiet elements fall asleep. It needs fz_lo empty (no fused_pass: its
    chunks are not the live counts'). While sleeping, the grid bins only the elements near
    activity (_near_grid: those within reach of the moved elements and of the large
    bodies, found chunk by chunk, activity.near_elements) while fewer than half the
    element chunks are live, so a refresh costs what the awake part of the scene costs;
    the large pass re-bins when a body leaves the box the grid covers. While no element
    sleeps the passes get no live lists, so they run their copies without the sleeping
    tests (the same sums; act.stats[S_ALL_AWAKE] counts those substeps). With
    act.settle == 0, act.awake all 1 and act.el_live, act.sp_live empty, the passes compute
    what they compute without it.
    Returns (status, steps_done, nb, nf, arrays..., n_rebuilds, n_refreshes, n_missed,
    n_fused (substeps run by fused_pass), nbr_idx, cell_start) with status 0 ok, 1 non-finite state.
    (~240 lines: the substep loop as one piece; it is rewritten by the activity-driven
    scheduling to come, its laws and passes live in their modules.)"""
    dt, gx, gy, gz, lin_damp, ext_force, mat = loads
    max_cells_factor, h_min, rmax_small, skin, verify_lists, nth = opts
    (pos, vel, quat, omega, pos_o, vel_o, quat_o, omega_o, radius, mass, inertia, obj, active, small, edem,
     kinematic, kin_body, kin_local, kin_pose) = state
    (pairs, intact, sp_ptr, sp_idx, sp_sign, sp_other, sp_geom, sp_ends, obj_const, sp_code, fz_lo, fz_rng,
     sp_row, sp_stretch, sp_angle, sp_broke) = springs
    large_idx = bodies.large_idx
    lists_i, lists_f, counts, nbr_idx, pos_ref, disp2, use, intact_ref, cell_start, cell_elems, elem_cell, marks = lists
    ev_b_int, ev_b_real, ev_f_int, ev_f_real, w_buf, frac_buf = events
    n = pos.shape[0]
    sleep = act.settle > 0
    awake, wake = act.awake, act.wake
    if awake.shape[0] != n or wake.shape[0] < wake_size(n):
        raise ValueError("run_substeps: act.awake needs one flag per element, act.wake activity.wake_size(n) flags")
    if lists_i.shape[0] < 6 or lists_f.shape[0] < 12:
        raise ValueError("run_substeps: lists_i needs 6 entries, lists_f 12")
    if sleep and fz_lo.shape[0] > 0:
        raise ValueError("run_substeps: sleeping (act.settle > 0) runs without fused_pass: give no fuse plan")
    aspr = ActSprings(sp_ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row)
    g_abs = np.sqrt(gx * gx + gy * gy + gz * gz)
    if sleep:
        for i in range(n):      # an applied force wakes (such elements do not sleep)
            if awake[i] != 1 and (ext_force[i, 0] != 0.0 or ext_force[i, 1] != 0.0 or ext_force[i, 2] != 0.0):
                ask_wake(wake, n, i)
        apply_wakes(act, aspr, S_WAKE_CONTACT)
    # (the sweeps run on the substep count, not per call, so that a run does not depend on
    # how its substeps are split into calls)
    nb_seen = 0
    if sp_broke.shape[0] % 8 != 0 or sp_broke.shape[0] < pairs.shape[0]:
        raise ValueError("run_substeps: sp_broke needs n_springs entries padded with zeros to a multiple of 8")
    if (sp_geom.shape[0] != pairs.shape[0] or sp_ends.shape[0] != pairs.shape[0]
            or obj_const.shape[0] != mat.shape[0] or sp_code.shape[0] != sp_idx.shape[0]):
        raise ValueError("run_substeps: sp_geom and sp_ends need one row per spring, obj_const one per object "
                         "(spring_constants) and sp_code one entry per CSR slot (spring_codes)")
    kin_next = np.empty_like(kin_pose)
    nb_tot = 0
    nf_tot = 0
    max_cells = max_cells_factor * n + 64
    status = 0
    done = 0
    # the candidate lists of the previous call, unless the caller changed what they rest on
    rebuild = not (lists_i[0] == 1 and lists_f[4] == skin and lists_f[5] == h_min)
    for i in range(n):
        u = 1 if (active[i] and small[i]) else 0
        if u > use[i]:       # listed now, not then (one no longer listed is skipped as inactive)
            rebuild = True
        use[i] = u
    if not sleep and lists_i[5] == 1:
        rebuild = True       # the kept grid bins only what was near activity: the large pass needs all
    nbr_stride = lists_i[1] if not rebuild else 17   # row width (16 + a scratch slot); widened on overflow
    if nbr_idx.shape[0] < nbr_stride * n + 1:
        nbr_idx = np.empty(nbr_stride * n + 1, np.int64)
    if cell_start.shape[0] < 65:
        cell_start = np.zeros(65, np.int64)
    lo = lists_f[0:3].copy()
    h = lists_f[3] if not rebuild else h_min
    dims = lists_i[2:5].copy()
    if not rebuild:
        for s in range(pairs.shape[0]):
            if intact[s] == intact_ref[s]:
                continue
            if intact[s]:      # bonded again: the pair must leave the rows
                rebuild = True
                break
            if not (_row_append(pairs[s, 0], pairs[s, 1], counts, nbr_stride, nbr_idx)
                    and _row_append(pairs[s, 1], pairs[s, 0], counts, nbr_stride, nbr_idx)):
                rebuild = True
                break
    half_skin2 = (0.5 * skin) ** 2
    n_moved = 0              # listed elements moved more than skin/2 (or not finite)
    if not rebuild:
        for i in range(n):   # |x - pos_ref|^2 (m^2), as the element pass leaves it
            d2 = _disp2(pos, pos_ref, i) if use[i] else 0.0
            disp2[i] = d2
            if not (d2 <= half_skin2):
                n_moved += 1
    lists_i[0] = 0           # valid again once the call ends well
    n_rebuilds = 0
    n_refreshes = 0
    n_missed = 0
    h_local = h_min + 0.5 * skin      # local_refresh widens the range by up to skin/2
    refresh2 = (REFRESH_FRACTION * 0.5 * skin) ** 2
    local_max = n // 8
    can_fuse = fz_lo.shape[0] > 0
    nchf = fz_rng.shape[0]
    if can_fuse and (fz_lo.shape[0] != nchf + 1 or nchf != (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS
                     or fz_lo[nchf] != pairs.shape[0]):
        raise ValueError("run_substeps: fz_lo and fz_rng are not fuse_plan's for these elements and springs")
    fz_state = np.zeros(2 * nchf, np.int64)
    brk = np.zeros(n if can_fuse else 0, np.uint8)
    n_new = 0
    n_fused = 0
    every = np.zeros(0, np.int64)      # moved_elements over all chunks
    sel = np.empty(n if sleep else 0, np.int64)     # the elements a near grid bins (sel[:nsel])
    nsel = 0
    ext = np.empty(n if sleep else 0)                # their displacements for local_refresh_moved
    gq = np.full(6, np.inf)            # the box the grid covers (lo, hi; sleeping): none yet
    gq[3:] = -np.inf
    near = lists_i[5] == 1             # the grid is a near grid (the kept one: as the last call left it)
    if not rebuild:                    # the kept grid goes on: so does the box it covers
        if near:
            gq[:] = lists_f[6:12]
        else:
            gq[:3] = -np.inf
            gq[3:] = np.inf
    reach_b = rmax_small + 2.0 * skin  # of a large body's surface: what its pass may touch, and a skin of travel
    # the chunks the passes run while elements sleep, rebuilt only when a count may have
    # changed (a wake-up, a sleep, a settled copy): the same lists as a scan every substep
    el_list = _live_list(act.el_live)
    sp_list = _live_list(act.sp_live)
    # with every element awake the passes run their copies without the sleeping tests (the
    # same sums: nothing to skip, no one to wake), as with sleeping off
    no_chunks = np.zeros(0, np.int64)
    all_awake = sleep and none_asleep(awake, el_list.shape[0], act.el_live.shape[0])
    seen_w = act.stats[S_WAKEUPS]
    seen_s = act.stats[S_SLEEPS]
    counts_moved = False
    for st in range(nsteps):
        t = (step0 + st) * dt
        if sleep and (counts_moved or act.stats[S_WAKEUPS] != seen_w or act.stats[S_SLEEPS] != seen_s):
            el_list = _live_list(act.el_live)
            sp_list = _live_list(act.sp_live)
            all_awake = none_asleep(awake, el_list.shape[0], act.el_live.shape[0])
            seen_w = act.stats[S_WAKEUPS]
            seen_s = act.stats[S_SLEEPS]
            counts_moved = False
        large_ok = True
        for bb in range(large_idx.shape[0]):
            j = large_idx[bb]
            for c in range(3):
                if not np.isfinite(pos[j, c]):
                    large_ok = False
        kinematic_advance(dt, kin_pose, kin_next)
        fuse = can_fuse and large_ok and not rebuild and n_moved == 0
        if fuse:
            n_fused += 1
            # pore springs and element forces and integration in one sweep, with the
            # fracture test (eq. 3-4) on the start-of-step energies
            nb, nf, n_new = fused_pass(loads, Elements(pos, vel, quat, omega, radius, mass, inertia, obj, active,
                                                       small, edem, awake, wake),
                                       Kinematics(kinematic, kin_body, kin_local, kin_next),
                                       SpringSide(sp_ptr, sp_code, sp_row, sp_broke, sp_other),
                                       SpringRows(sp_ends, sp_geom, obj_const, intact, sp_row, sp_stretch, sp_angle,
                                                  sp_broke),
                                       Candidates(counts, nbr_stride, nbr_idx), bodies, polys,
                                       ElementOut(pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_buf, frac_buf),
                                       half_skin2, True, (fz_lo, fz_rng, fz_state, brk), nth)
        else:
            # pore springs: stretch, break, force, energy
            nb = spring_pass(pos, vel, quat, omega, sp_ends, sp_geom, obj, obj_const, intact, sp_row, sp_stretch,
                             sp_angle, sp_broke, awake,
                             (no_chunks, no_chunks) if all_awake else (act.sp_live, sp_list), nth)
        # springs broken by stretch/rotation: record and apply in one pass
        if nb > 0:
            nb_tot, rebuild, ev_b_int, ev_b_real = _apply_breaks(
                t, nb, nb_tot, (pairs, intact, sp_broke, sp_stretch, sp_angle, sp_row), pos,
                (counts, nbr_stride, nbr_idx), rebuild, (ev_b_int, ev_b_real))
        # candidate list over active small elements (grid, 27 cells), rebuilt when needed;
        # use (the listed elements) changes only where an element fractures (below) and
        # n_moved is the element pass's count of the last substep
        if not large_ok:
            status = 1
            break
        redo = not fuse      # element pass to do: not fused, or a row overflowed above
        if n_moved > local_max:
            rebuild = True
        if n_moved > 0 and not rebuild:
            moved = moved_elements(use, disp2, refresh2, act.el_live if sleep else every)
            if sleep and 2 * el_list.shape[0] < act.el_live.shape[0]:
                ok, lo, h, dims, cell_start, nsel = _near_grid(pos, radius, use, moved, h_local,
                                                               (large_idx, active, reach_b), act, sel, max_cells_factor,
                                                               (cell_start, cell_elems, elem_cell), gq)
                near = True
            else:            # most of the scene awake: binning all is cheaper than finding the near part
                ok, lo, h, dims, cell_start = _grid(pos, use, h_local, max_cells, cell_start, cell_elems, elem_cell)
                nsel = 0
                near = False
                gq[:3] = -np.inf
                gq[3:] = np.inf
            if not ok:
                status = 1
                break
            if local_refresh_moved(moved, pos, radius, skin, Grid(lo, h, dims, cell_start, cell_elems),
                                   Bonds(sp_ptr, sp_other, sp_idx, intact), marks,
                                   Candidates(counts, nbr_stride, nbr_idx), disp2, pos_ref, sel[:nsel],
                                   ext if near else ext[:0]):
                n_refreshes += 1
            else:
                rebuild = True
        if rebuild:
            ok, lo, h, dims, cell_start = _grid(pos, use, h_min, max_cells, cell_start, cell_elems, elem_cell)
            if not ok:
                status = 1
                break
            near = False
            gq[:3] = -np.inf
            gq[3:] = np.inf
            while True:
                cmax = nbr_build(pos, radius, use, skin, Grid(lo, h, dims, cell_start, cell_elems),
                                 Bonds(sp_ptr, sp_other, sp_idx, intact), counts, nbr_stride, nbr_idx, marks)
                if cmax < nbr_stride:
                    break
                nbr_stride = cmax + cmax // 4 + 5
                nbr_idx = np.empty(nbr_stride * n + 1, np.int64)
            for i in range(n):
                for c in range(3):
                    pos_ref[i, c] = pos[i, c]
            rebuild = False
            n_rebuilds += 1
            redo = True
        if verify_lists:
            n_missed += verify_candidates(pos, radius, use, sp_ptr, sp_other, sp_idx, intact, counts, nbr_stride,
                                          nbr_idx)
        # element forces and integration; fracture test (eq. 3-4) on the start-of-step energies
        detect = True
        while True:
            if redo:
                nf, n_new = element_pass(loads, Elements(pos, vel, quat, omega, radius, mass, inertia, obj, active,
                                                         small, edem, awake, wake),
                                         Kinematics(kinematic, kin_body, kin_local, kin_next),
                                         SpringSide(sp_ptr, sp_code, sp_row, sp_broke, sp_other),
                                         Candidates(counts, nbr_stride, nbr_idx), bodies, polys,
                                         ElementOut(pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_buf, frac_buf),
                                         half_skin2, detect,
                                         (no_chunks, no_chunks) if all_awake else (act.el_live, el_list), nth)
            redo = True
            if nf == 0:
                break
            # elements fracture: record them, remove them and their springs, and do the
            # pass again (rare: a step is integrated twice only when an element leaves)
            nf_tot, ev_f_int, ev_f_real = _record_fractures(t, nf, nf_tot, frac_buf, w_buf,
                                                            (obj, mass, pos, vel, quat), mat, (ev_f_int, ev_f_real))
            # apply: springs of fractured elements (those broken by stretch/rotation are done)
            nb_tot, ev_b_int, ev_b_real = _remove_fractured(t, frac_buf, active, use,
                                                            (pairs, intact, sp_ptr, sp_idx, sp_row),
                                                            (obj, pos, quat), mat, nb_tot, (ev_b_int, ev_b_real))
            detect = False
        n_moved = n_new
        if sleep and not _covers(gq, pos, radius, active, large_idx, reach_b):
            ok, lo, h, dims, cell_start, nsel = _near_grid(pos, radius, use, every, h_local,
                                                           (large_idx, active, reach_b), act, sel, max_cells_factor,
                                                           (cell_start, cell_elems, elem_cell), gq)
            near = True
            if not ok:
                status = 1
                break
        large_pass(loads, Elements(pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem, awake, wake),
                   kinematic,
                   (lo, h, dims, cell_start, cell_elems), rmax_small + skin, bodies, polys,
                   (pos_o, vel_o, quat_o, omega_o))
        pos, pos_o = pos_o, pos
        vel, vel_o = vel_o, vel
        quat, quat_o = quat_o, quat
        omega, omega_o = omega_o, omega
        kin_pose[:] = kin_next
        done += 1
        if all_awake:
            act.stats[S_ALL_AWAKE] += 1
        if sleep:
            counts_moved = act.stats[S_NJUST] > 0     # settle_copies lowers chunk counts
            settle_copies(act)
            if nb_tot > nb_seen:
                wake_near_breaks(act, aspr, ev_b_int, nb_seen, nb_tot)
                nb_seen = nb_tot
            apply_wakes(act, aspr, S_WAKE_CONTACT)
            check_boundary(act, aspr, sp_geom)
            if (step0 + st + 1) % SLEEP_CHECK_STEPS == 0:
                sweep_wake(act, aspr, pos, vel, radius, active, use, large_idx, rmax_small + skin,
                           2 * SLEEP_CHECK_STEPS * dt, g_abs)
                sleep_check(act, aspr, (vel, omega, radius, active, ext_force))
    if status == 0 and not rebuild:
        lists_i[0] = 1
        lists_i[1] = nbr_stride
        for c in range(3):
            lists_i[2 + c] = dims[c]
            lists_f[c] = lo[c]
        lists_f[3] = h
        lists_i[5] = 1 if near else 0
        lists_f[6:12] = gq
        lists_f[4] = skin
        lists_f[5] = h_min
        for s in range(pairs.shape[0]):
            intact_ref[s] = intact[s]
    return (status, done, nb_tot, nf_tot, pos, vel, quat, omega, pos_o, vel_o, quat_o, omega_o,
            ev_b_int, ev_b_real, ev_f_int, ev_f_real, n_rebuilds, n_refreshes, n_missed, n_fused, nbr_idx, cell_start)


@njit(cache=True)
def _near_grid(pos, radius, use, moved, reach_m, bodies, act, sel, cells_per, grid_arrays, gq):
    """The grid (cell size reach_m) of the used elements within reach_m of an element in
    moved, or within r + reach_b + reach_m of an active large body (bodies = (large_idx,
    active, reach_b); reach_m more, so that it serves the large pass for a while), found
    with activity.near_elements; gq = the box it covers. At most cells_per * k + 64 cells
    for the k elements binned (the full grid's rule for n): a box stretched by a few pieces
    flying far would otherwise cost its volume in cells at every refresh (a row of walls,
    1M elements: frames 5x one wall's by 0.3 s). grid_arrays = (cell_start, cell_elems,
    elem_cell). Returns (ok, lo, h, dims, cell_start, k): sel[:k] binned; ok False when an
    awake position is not finite."""
    large_idx, active, reach_b = bodies
    cell_start, cell_elems, elem_cell = grid_arrays
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for m in moved:
        for c in range(3):
            lo[c] = min(lo[c], pos[m, c] - reach_m)
            hi[c] = max(hi[c], pos[m, c] + reach_m)
    for bb in range(large_idx.shape[0]):
        j = large_idx[bb]
        if active[j]:
            r = radius[j] + reach_b + reach_m
            for c in range(3):
                lo[c] = min(lo[c], pos[j, c] - r)
                hi[c] = max(hi[c], pos[j, c] + r)
    act.stats[S_NEAR_GRIDS] += 1
    if moved.shape[0] == 0:
        act.stats[S_BODY_GRIDS] += 1
    k = near_elements(act, pos, use, lo, hi, sel)
    if k < 0:
        return False, lo, reach_m, np.ones(3, np.int64), cell_start, 0
    glo, h, dims, cell_start = grid_build_list(pos, sel, k, reach_m, cells_per * k + 64, cell_start, cell_elems,
                                               elem_cell)
    gq[:3] = lo
    gq[3:] = hi
    return True, glo, h, dims, cell_start, k


@njit(cache=True)
def _covers(gq, pos, radius, active, large_idx, reach_b):
    """The box gq (lo, hi) holds every active large body's sphere grown by reach_b."""
    for bb in range(large_idx.shape[0]):
        j = large_idx[bb]
        if not active[j]:
            continue
        r = radius[j] + reach_b
        for c in range(3):
            if not (pos[j, c] - r >= gq[c] and pos[j, c] + r <= gq[3 + c]):
                return False
    return True


@njit(cache=True)
def _apply_breaks(t, nb, nb_tot, springs, pos, cand, rebuild, ev_b):
    """The springs that broke by stretch or rotation in this substep (sp_broke: their
    causes, read 8 flags at a time, its length padded to a multiple of 8 with zeros; a
    byte-by-byte scan of all springs whenever one broke cost ~15 % of a step): made not
    intact, their pairs put in both candidate rows (not needed when the rows are rebuilt
    before the element pass anyway), and recorded at time t (s) in ev_b = (ev_b_int,
    ev_b_real) from row nb_tot. springs = (pairs, intact, sp_broke, sp_stretch, sp_angle,
    sp_row); cand = (counts, nbr_stride, nbr_idx). Returns (nb_tot, rebuild, ev_b_int,
    ev_b_real): rebuild True when a row overflowed."""
    pairs, intact, sp_broke, sp_stretch, sp_angle, sp_row = springs
    counts, nbr_stride, nbr_idx = cand
    ev_b_int, ev_b_real = ev_b
    if nb_tot + nb > ev_b_int.shape[0]:
        ev_b_int = _grow2(ev_b_int, nb_tot + nb)
        ev_b_real = _grow2(ev_b_real, nb_tot + nb)
    broke_words = sp_broke.view(np.uint64)
    for wi in range(broke_words.shape[0]):
        if broke_words[wi] == 0:
            continue
        for s in range(8 * wi, 8 * wi + 8):
            if not sp_broke[s]:
                continue
            intact[s] = 0
            a = pairs[s, 0]
            b = pairs[s, 1]
            # the pair may touch from now on: into both candidate rows
            if not rebuild:
                if not (_row_append(a, b, counts, nbr_stride, nbr_idx)
                        and _row_append(b, a, counts, nbr_stride, nbr_idx)):
                    rebuild = True
            ev_b_int[nb_tot, 0] = s
            ev_b_int[nb_tot, 1] = a
            ev_b_int[nb_tot, 2] = b
            ev_b_int[nb_tot, 3] = sp_broke[s]
            ev_b_real[nb_tot, 0] = t
            for c in range(3):
                ev_b_real[nb_tot, 1 + c] = 0.5 * (pos[a, c] + pos[b, c])
            ev_b_real[nb_tot, 4] = sp_stretch[s]
            ev_b_real[nb_tot, 5] = sp_angle[s]
            ev_b_real[nb_tot, 6] = sp_row[s, 7]      # its energy k_p/2 |dx|^2 at the break
            ev_b_real[nb_tot, 7] = 0.0
            nb_tot += 1
    return nb_tot, rebuild, ev_b_int, ev_b_real


@njit(cache=True)
def _record_fractures(t, nf, nf_tot, frac_buf, w_buf, elems, mat, ev_f):
    """The nf elements with frac_buf set, recorded at time t (s) in ev_f = (ev_f_int,
    ev_f_real) from row nf_tot, with their W_I (w_buf), W_I / m and R_max (eq. 4,
    laws.fracture_radius). elems = (obj, mass, pos, vel, quat) at the start of the
    substep. Returns (nf_tot, ev_f_int, ev_f_real)."""
    obj, mass, pos, vel, quat = elems
    ev_f_int, ev_f_real = ev_f
    n = frac_buf.shape[0]
    if nf_tot + nf > ev_f_int.shape[0]:
        ev_f_int = _grow2(ev_f_int, nf_tot + nf)
        ev_f_real = _grow2(ev_f_real, nf_tot + nf)
    for i in range(n):
        if frac_buf[i]:
            o = obj[i]
            w = w_buf[i]
            wm = w / mass[i]
            ev_f_int[nf_tot, 0] = i
            ev_f_real[nf_tot, 0] = t
            ev_f_real[nf_tot, 1] = w
            ev_f_real[nf_tot, 2] = wm
            ev_f_real[nf_tot, 3] = fracture_radius(w, mass[i], mat[o, C_B])
            ev_f_real[nf_tot, 4] = mass[i]
            for c in range(3):
                ev_f_real[nf_tot, 5 + c] = pos[i, c]
                ev_f_real[nf_tot, 8 + c] = vel[i, c]
            for c in range(4):
                ev_f_real[nf_tot, 11 + c] = quat[i, c]
            ev_f_real[nf_tot, 15] = mat[o, R_DUST]
            nf_tot += 1
    return nf_tot, ev_f_int, ev_f_real


@njit(cache=True)
def _remove_fractured(t, frac_buf, active, use, springs, elems, mat, nb_tot, ev_b):
    """The elements with frac_buf set leave EDEM (active, use 0) and their springs still
    intact break (cause 3: force and torque rows zeroed, the energy kept), recorded at
    time t in ev_b = (ev_b_int, ev_b_real) from row nb_tot with the stretch the energy
    gives and the relative rotation. springs = (pairs, intact, sp_ptr, sp_idx, sp_row);
    elems = (obj, pos, quat). Returns (nb_tot, ev_b_int, ev_b_real)."""
    pairs, intact, sp_ptr, sp_idx, sp_row = springs
    obj, pos, quat = elems
    ev_b_int, ev_b_real = ev_b
    n = frac_buf.shape[0]
    for i in range(n):
        if frac_buf[i]:
            active[i] = 0
            use[i] = 0
            for q in range(sp_ptr[i], sp_ptr[i + 1]):
                s = sp_idx[q]
                if intact[s]:
                    intact[s] = 0
                    for c in range(3):     # force and torque (the energy is kept)
                        sp_row[s, c] = 0.0
                        sp_row[s, 4 + c] = 0.0
                    if nb_tot + 1 > ev_b_int.shape[0]:
                        ev_b_int = _grow2(ev_b_int, nb_tot + 1)
                        ev_b_real = _grow2(ev_b_real, nb_tot + 1)
                    a = pairs[s, 0]
                    b = pairs[s, 1]
                    ev_b_int[nb_tot, 0] = s
                    ev_b_int[nb_tot, 1] = a
                    ev_b_int[nb_tot, 2] = b
                    ev_b_int[nb_tot, 3] = 3
                    ev_b_real[nb_tot, 0] = t
                    for c in range(3):
                        ev_b_real[nb_tot, 1 + c] = 0.5 * (pos[a, c] + pos[b, c])
                    kp = mat[obj[a], K_P]
                    es = max(sp_row[s, 7], 0.0)     # its energy k_p/2 |dx|^2 now
                    ev_b_real[nb_tot, 4] = np.sqrt(2.0 * es / kp) if kp > 0 else 0.0
                    dq = abs(quat[a, 0] * quat[b, 0] + quat[a, 1] * quat[b, 1] + quat[a, 2] * quat[b, 2]
                             + quat[a, 3] * quat[b, 3])
                    ev_b_real[nb_tot, 5] = 2.0 * np.arccos(min(dq, 1.0))
                    ev_b_real[nb_tot, 6] = es
                    ev_b_real[nb_tot, 7] = 0.0
                    nb_tot += 1
    return nb_tot, ev_b_int, ev_b_real
