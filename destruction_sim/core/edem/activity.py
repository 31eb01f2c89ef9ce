"""Sleeping elements: which elements a substep integrates (cost that follows activity).

Contract
--------
``awake`` (n,) uint8 per element: 1 awake (integrated; its springs and contacts
computed), 0 asleep (not integrated, its springs to other sleeping elements not
recomputed: both state buffers hold its pose, so nothing is written), 2 asleep since the
last substep (the element pass copies it once into the other buffer, then it is 0).
With sleeping off every element stays 1 and the passes compute what they always did,
bit for bit. Large bodies and kinematic elements never sleep.

Awake elements keep interacting with sleeping ones: a spring with one awake end is
computed every substep (its force on the awake end from the sleeping end's frozen pose),
and so is a contact of an awake element with a sleeping one.

Falling asleep (``sleep_check``, every SLEEP_CHECK_STEPS substeps): an element whose
speed, surface speed from spin (|w| r) and speed relative to each bonded neighbour all
stayed below ``v_sleep[i]`` for SETTLE_TIME. ``v_sleep`` is tied to the break criterion,
not to a game engine's default: ``sleep_speed`` = SLEEP_FRACTION of the element's
shortest break stretch per SLEEP_REF_TIME (1e-3 m springs: 1e-4 m/s; game engines use
0.03-0.8 m/s, at which such a spring reaches its break stretch within a frame). The
element's velocity and spin are set to zero (it is at rest from then on).

Waking (any of):

* a contact: an awake element or a large body touches it (the passes write ``wake``
  through ``ask_wake``; ``apply_wakes`` applies the requests between substeps, so no pass
  reads a flag that another thread writes);
* strain: a spring with one sleeping end, whose stretch |dx| moved by more than
  WAKE_FRACTION of its break stretch since it became half asleep (``check_boundary``, on
  the list ``bnd`` of such springs, kept as elements wake and sleep);
* a break: a spring of the element or of a bonded neighbour broke, or a neighbour
  fractured (``wake_near_breaks``);
* a body on its way: a large body's sphere, grown by how far it can travel until the
  next check (speed and gravity over 2 check intervals) and the candidate skin
  (``sweep_wake``), reaches it, so the ball wakes the wall before it touches it;
* the scene: an applied force (such elements never sleep), spawned elements (awake),
  ``EdemSim.wake_all``.

Cheap sleeping: the passes run only the chunks of elements (BALANCE_ELEMENTS) or of
springs (BALANCE_SPRING_BLOCKS x SPRING_LANES) whose ``el_live`` / ``sp_live`` (the
number of its elements not fully asleep / of awake spring ends) is not 0, from lists
run_substeps rebuilds when a count may have changed; these counts are kept by
``set_awake`` / ``set_asleep`` / ``settle_copies``, the only places that change ``awake``.
While every element is awake (``none_asleep``; the paper's walls after the impact) the
passes get no lists and run as with sleeping off: the same sums without the sleeping tests.

``wake`` (wake_size(n),) uint8: one request flag per element (n padded to a multiple of
8), then one flag per WAKE_BLOCK elements saying that a request may be in that block, so
that ``apply_wakes`` reads the blocks asked for, not n flags (at 1M elements the scan of
every flag was ~0.4 ms a substep).

``stats`` (STATS,) int64, updated in place: see the S_* indices.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .materials import K_P
from .scheduler import BALANCE_ELEMENTS, BALANCE_SPRING_BLOCKS
from .springs import SPRING_LANES

SLEEP_FRACTION = 0.01      # of the shortest break stretch ...
SLEEP_REF_TIME = 0.1       # s ... per this time: the sleep speed (a drift of 1 % of a break stretch in 0.1 s)
SETTLE_TIME = 0.05         # s below the sleep speed before an element sleeps (3 frames at 60 Hz)
SLEEP_CHECK_STEPS = 10     # substeps between sleep checks and large-body sweeps
WAKE_FRACTION = 0.02       # of the break stretch: the stretch change that wakes a sleeping end
# an object built at rest starts asleep (EdemSim): the sag under gravity it leaves out moves
# a spring by less than this fraction of its break stretch (test_edem_sleep measures ~4 %)
START_TOLERANCE = 0.06
SPRING_CHUNK = BALANCE_SPRING_BLOCKS * SPRING_LANES
WAKE_SHIFT = 9             # a block flag of wake per 2**WAKE_SHIFT elements
WAKE_BLOCK = 1 << WAKE_SHIFT

# stats indices
S_NBND = 0        # springs in the boundary list
S_WAKEUPS = 1     # wake-ups so far (all causes)
S_SLEEPS = 2      # elements put to sleep so far
S_NJUST = 3       # elements in just_slept (flag 2)
S_WAKE_CONTACT = 4
S_WAKE_STRAIN = 5
S_WAKE_BREAK = 6
S_WAKE_SWEEP = 7
S_NEAR_GRIDS = 8  # grids binned near activity (driver._near_grid), of them for the large pass alone:
S_BODY_GRIDS = 9
S_ALL_AWAKE = 10  # substeps run with every element awake (the passes without their sleeping tests)
STATS = 11


def sleep_speed(break_stretch):
    """The sleep speed (m/s) of an element whose shortest break stretch is ``break_stretch`` (m)."""
    return SLEEP_FRACTION * break_stretch / SLEEP_REF_TIME


@njit(cache=True)
def spring_stretch(s, ends, obj, mat, sp_row):
    """|dx| (m) of spring s from its energy k_p/2 |dx|^2 at its last substep (sp_row[s, 7],
    spring_pass; negative before the first: 0)."""
    kp = mat[obj[ends[s, 0]], K_P]
    e = sp_row[s, 7]
    return np.sqrt(2.0 * e / kp) if (kp > 0.0 and e > 0.0) else 0.0


@njit(cache=True)
def _bnd_add(s, ends, obj, mat, sp_row, bnd, bnd_in, bnd_ref, stats):
    if bnd_in[s]:
        return
    bnd_in[s] = 1
    bnd[stats[S_NBND]] = s
    stats[S_NBND] += 1
    bnd_ref[s] = spring_stretch(s, ends, obj, mat, sp_row)


@njit(cache=True)
def wake_size(n):
    """Length of the wake array for n elements: n flags padded to 8, then the block flags
    padded to 8."""
    blocks = -(-n // WAKE_BLOCK)
    return -(-n // 8) * 8 + -(-blocks // 8) * 8


@njit(cache=True, inline="always")
def ask_wake(wake, n, j):
    """Ask for the wake-up of element j (of n) after the substep: its flag and its block's."""
    wake[j] = 1
    wake[-(-n // 8) * 8 + (j >> WAKE_SHIFT)] = 1


@njit(cache=True)
def set_awake(i, act, springs):
    """Wake element i (no-op when awake): its chunk counts, its springs' awake ends, and
    its springs to sleeping elements into the boundary list."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    if awake[i] == 1:
        return
    if awake[i] == 0:
        el_live[i // BALANCE_ELEMENTS] += 1
        ch_ok[i // BALANCE_ELEMENTS] = 0       # its chunk's box may move from now on
    awake[i] = 1
    quiet[i] = 0
    stats[S_WAKEUPS] += 1
    for q in range(sp_ptr[i], sp_ptr[i + 1]):
        s = sp_idx[q]
        sp_live[s // SPRING_CHUNK] += 1
        if intact[s] and awake[sp_other[q]] != 1:
            _bnd_add(s, ends, obj, mat, sp_row, bnd, bnd_in, bnd_ref, stats)


@njit(cache=True)
def set_asleep(i, act, springs, vel, omega):
    """Put element i to sleep (at rest: velocity and spin 0); flag 2 until the element
    pass has copied it once."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    if awake[i] != 1:
        return
    awake[i] = 2
    just[stats[S_NJUST]] = i
    stats[S_NJUST] += 1
    stats[S_SLEEPS] += 1
    for c in range(3):
        vel[i, c] = 0.0
        omega[i, c] = 0.0
    for q in range(sp_ptr[i], sp_ptr[i + 1]):
        s = sp_idx[q]
        sp_live[s // SPRING_CHUNK] -= 1
        if intact[s] and awake[sp_other[q]] == 1:
            _bnd_add(s, ends, obj, mat, sp_row, bnd, bnd_in, bnd_ref, stats)


@njit(cache=True)
def settle_copies(act):
    """After a substep's element pass: the elements flagged 2 have been copied: now 0."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    for k in range(stats[S_NJUST]):
        i = just[k]
        if awake[i] == 2:
            awake[i] = 0
            el_live[i // BALANCE_ELEMENTS] -= 1
    stats[S_NJUST] = 0


@njit(cache=True)
def apply_wakes(act, springs, cause):
    """Wake the elements asked for in ``wake`` (cleared), reading only the blocks whose
    flag is set; count them in stats[cause]. Returns how many woke."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    n = awake.shape[0]
    pad = -(-n // 8) * 8
    words = wake[:pad].view(np.uint64)
    nw = 0
    for b in range(-(-n // WAKE_BLOCK)):
        if wake[pad + b] == 0:
            continue
        wake[pad + b] = 0
        for wi in range(b * (WAKE_BLOCK // 8), min((b + 1) * (WAKE_BLOCK // 8), pad // 8)):
            if words[wi] == 0:
                continue
            for i in range(8 * wi, 8 * wi + 8):
                if wake[i]:
                    wake[i] = 0
                    if i < n and awake[i] != 1:
                        set_awake(i, act, springs)
                        nw += 1
    stats[cause] += nw
    return nw


@njit(cache=True)
def check_boundary(act, springs, geom):
    """The springs with exactly one sleeping end: wake that end when the stretch moved by
    more than WAKE_FRACTION of the break stretch (sqrt(geom[s, 3])) since the spring
    entered the list; drop the springs no longer half asleep (or broken). Returns how
    many woke."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    k = 0
    n_req = 0
    for r in range(stats[S_NBND]):
        s = bnd[r]
        a = ends[s, 0]
        b = ends[s, 1]
        wa = awake[a] == 1
        wb = awake[b] == 1
        if (not intact[s]) or wa == wb:
            bnd_in[s] = 0
            continue
        d = spring_stretch(s, ends, obj, mat, sp_row)
        if abs(d - bnd_ref[s]) > WAKE_FRACTION * np.sqrt(geom[s, 3]):
            bnd_in[s] = 0           # both ends awake from now on
            ask_wake(wake, awake.shape[0], b if wa else a)
            n_req += 1
            continue
        bnd[k] = s
        k += 1
    stats[S_NBND] = k
    if n_req == 0:
        return 0
    return apply_wakes(act, springs, S_WAKE_STRAIN)


@njit(cache=True)
def _wake_ring(x, act, springs):
    """Wake x and its bonded neighbours (their springs intact or not)."""
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    set_awake(x, act, springs)
    for q in range(sp_ptr[x], sp_ptr[x + 1]):
        set_awake(sp_other[q], act, springs)


@njit(cache=True)
def wake_near_breaks(act, springs, ev_b_int, k0, k1):
    """The spring-break events k0 <= k < k1 (ev_b_int rows: spring, a, b, cause): wake
    both ends and their bonded neighbours (a fracture's springs break with cause 3, so
    its neighbours wake too)."""
    stats = act.stats
    w0 = stats[S_WAKEUPS]
    for k in range(k0, k1):
        _wake_ring(ev_b_int[k, 1], act, springs)
        _wake_ring(ev_b_int[k, 2], act, springs)
    stats[S_WAKE_BREAK] += stats[S_WAKEUPS] - w0


@njit(cache=True)
def sleep_check(act, springs, state):
    """Every SLEEP_CHECK_STEPS substeps: count the quiet time of each awake element that
    may sleep (v_sleep > 0, active, no applied force) and put to sleep those quiet for
    act.settle substeps (only the chunks with a live element hold awake ones).
    state = (vel, omega, radius, active, ext_force)."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    vel, omega, radius, active, ext_force = state
    n = awake.shape[0]
    for ch in range(el_live.shape[0]):
        if el_live[ch] == 0:
            continue
        for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, n)):
            vs = v_sleep[i]
            if awake[i] != 1 or vs <= 0.0 or not active[i]:
                continue
            vs2 = vs * vs
            ok = (ext_force[i, 0] == 0.0 and ext_force[i, 1] == 0.0 and ext_force[i, 2] == 0.0)
            if ok:
                v2 = vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2
                w2 = (omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2) * radius[i] ** 2
                ok = v2 < vs2 and w2 < vs2
            if ok:
                for q in range(sp_ptr[i], sp_ptr[i + 1]):
                    if not intact[sp_idx[q]]:
                        continue
                    j = sp_other[q]
                    d2 = ((vel[j, 0] - vel[i, 0]) ** 2 + (vel[j, 1] - vel[i, 1]) ** 2
                          + (vel[j, 2] - vel[i, 2]) ** 2)
                    if not d2 < vs2:
                        ok = False
                        break
            if not ok:
                quiet[i] = 0
                continue
            quiet[i] += SLEEP_CHECK_STEPS
            if quiet[i] >= settle:
                set_asleep(i, act, springs, vel, omega)


@njit(cache=True)
def none_asleep(awake, n_live, n_chunks):
    """Every element awake (all flags 1), read only when every one of the n_chunks element
    chunks is live (n_live of them): the passes then need no sleeping tests."""
    if n_live != n_chunks:
        return False
    for a in awake:
        if a != 1:
            return False
    return True


@njit(cache=True)
def sweep_wake(act, springs, pos, vel, radius, active, use, large_idx, reach0, t_ahead, g):
    """Wake every sleeping element within a large body's reach over the next t_ahead s:
    |x_i - c| < r_body + reach0 + |v| t + g t^2 / 2 (reach0: largest element radius +
    skin). Fully asleep chunks are tested by their box first (chunk_box). Returns how many woke."""
    awake, stats, el_live, ch_box = act.awake, act.stats, act.el_live, act.ch_box
    n = pos.shape[0]
    w0 = stats[S_WAKEUPS]
    for bb in range(large_idx.shape[0]):
        j = large_idx[bb]
        if not active[j]:
            continue
        sp = np.sqrt(vel[j, 0] ** 2 + vel[j, 1] ** 2 + vel[j, 2] ** 2)
        reach = radius[j] + reach0 + sp * t_ahead + 0.5 * g * t_ahead * t_ahead
        r2 = reach * reach
        lo = np.empty(3)
        hi = np.empty(3)
        for c in range(3):
            lo[c] = pos[j, c] - reach
            hi[c] = pos[j, c] + reach
        for ch in range(el_live.shape[0]):
            if el_live[ch] == 0:
                chunk_box(ch, act, pos, use)
                if _disjoint(ch_box[ch], lo, hi):
                    continue
            for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, n)):
                if awake[i] == 1 or not use[i]:
                    continue
                d2 = (pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2 + (pos[i, 2] - pos[j, 2]) ** 2
                if d2 < r2:
                    set_awake(i, act, springs)
    nw = stats[S_WAKEUPS] - w0
    stats[S_WAKE_SWEEP] += nw
    return nw


@njit(cache=True, inline="always")
def _disjoint(box, lo, hi):
    """box (lo x y z, hi x y z) and the box lo..hi do not meet (an empty box meets nothing)."""
    return (box[0] > hi[0] or box[1] > hi[1] or box[2] > hi[2]
            or box[3] < lo[0] or box[4] < lo[1] or box[5] < lo[2])


@njit(cache=True)
def chunk_box(ch, act, pos, use):
    """act.ch_box[ch] = the bounding box (lo x y z, hi x y z; empty: lo > hi) of the used
    elements of a fully asleep chunk ch (el_live 0), kept (ch_ok) until one of them wakes:
    they do not move meanwhile."""
    if act.ch_ok[ch]:
        return
    box = act.ch_box[ch]
    for c in range(3):
        box[c] = np.inf
        box[3 + c] = -np.inf
    for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, pos.shape[0])):
        if use[i]:
            for c in range(3):
                box[c] = min(box[c], pos[i, c])
                box[3 + c] = max(box[3 + c], pos[i, c])
    act.ch_ok[ch] = 1


@njit(cache=True)
def near_elements(act, pos, use, lo, hi, sel):
    """The used elements inside the box lo..hi (m) into sel, ascending; returns how many,
    or -1 when an element of a live chunk has a position that is not finite. A fully
    asleep chunk is passed over in one test of its box (chunk_box), so the cost follows
    the awake chunks and the box, not the number of elements."""
    el_live, ch_box = act.el_live, act.ch_box
    n = pos.shape[0]
    k = 0
    for ch in range(el_live.shape[0]):
        live = el_live[ch] > 0
        if not live:
            chunk_box(ch, act, pos, use)
            if _disjoint(ch_box[ch], lo, hi):
                continue
        for i in range(ch * BALANCE_ELEMENTS, min((ch + 1) * BALANCE_ELEMENTS, n)):
            if not use[i]:
                continue
            x = pos[i, 0]
            y = pos[i, 1]
            z = pos[i, 2]
            if live and not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                return -1
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
                sel[k] = i
                k += 1
    return k


@njit(cache=True)
def rebuild_counts(act, springs):
    """el_live, sp_live and the boundary list from ``awake`` (after the elements or springs
    changed: spawns, a scene built). Every sleeping element is flagged 2: the scratch's
    second state buffer may be new, so it is copied once more."""
    settle, awake, wake, quiet, v_sleep, bnd, bnd_in, bnd_ref, el_live, sp_live, just, stats, ch_box, ch_ok = act
    ends, intact, sp_ptr, sp_idx, sp_other, obj, mat, sp_row = springs
    el_live[:] = 0
    sp_live[:] = 0
    ch_ok[:] = 0
    bnd_in[:] = 0
    stats[S_NBND] = 0
    stats[S_NJUST] = 0
    for i in range(awake.shape[0]):
        el_live[i // BALANCE_ELEMENTS] += 1
        if awake[i] != 1:   # the other buffer may be new (or never written): copied once more
            awake[i] = 2
            just[stats[S_NJUST]] = i
            stats[S_NJUST] += 1
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        na = 1 if awake[a] == 1 else 0
        nb = 1 if awake[b] == 1 else 0
        sp_live[s // SPRING_CHUNK] += na + nb
        if intact[s] and na != nb:
            _bnd_add(s, ends, obj, mat, sp_row, bnd, bnd_in, bnd_ref, stats)
