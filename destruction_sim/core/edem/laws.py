"""The EDEM laws as scalar ``@njit`` functions over numbers and array rows: one home for
each, and the reference the vector code (intrinsics.py) is tested against bit for bit.

- quaternion kinematics: ``_cross``, ``_qrot``, ``_qrot_inv``, ``_qintegrate``;
- the pore spring with its co-rotation, dashpot and break test: ``spring_row1``
  (vector twin ``intrinsics._spring_rows4``), and the element side of it,
  ``gather_rows1`` (vector twin ``intrinsics._gather_rows``);
- contact, normal spring and dashpot, tangential dashpot (Sect. 3.1.2):
  ``_contact_general``; the pair constants of two materials: ``_mix``;
- the energy a spring gives W_I (eq. 3) at a substep: ``spring_energy_sample``;
- the fracture law, eq. (4): ``fracture_radius``, the ``@njit`` twin of
  ``core.laws.bond_r_max`` on the specific energy W_I / m (tested equal to it);
- the integration step (semi-implicit Euler, Sect. 4.1): ``_integrate1`` and its
  orientation part ``_rotate`` (vector twin ``intrinsics._integrate4``).

Conventions: quaternions (x, y, z, w), rotating body axes to world axes; angular
velocities in world axes (rad/s); SI units.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .intrinsics import fma


@njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, inline="always")
def _qrot(qx, qy, qz, qw, vx, vy, vz):
    # v' = v + 2w (u x v) + 2 u x (u x v)
    tx, ty, tz = _cross(qx, qy, qz, vx, vy, vz)
    tx *= 2.0
    ty *= 2.0
    tz *= 2.0
    cx, cy, cz = _cross(qx, qy, qz, tx, ty, tz)
    return vx + qw * tx + cx, vy + qw * ty + cy, vz + qw * tz + cz


@njit(cache=True, inline="always")
def _qrot_inv(qx, qy, qz, qw, vx, vy, vz):
    return _qrot(-qx, -qy, -qz, qw, vx, vy, vz)


@njit(cache=True, inline="always")
def _qintegrate(qx, qy, qz, qw, wx, wy, wz, dt):
    """q' = exp(0.5 * omega * dt) (x) q, omega in world axes; normalised.
    The common case takes no square root and no division (element_pass: -10 %): the
    half angle enters through h^2 = (|w| dt / 2)^2 only, and q' (|q'|^2 = 1 + e, e of the
    order of rounding) is normalised by 1/sqrt(1 + e) = 1 - e/2 + 3 e^2/8 (error 5/16 |e|^3,
    below 1e-18 while |e| < 1e-6; beyond that the exact 1/sqrt)."""
    w2 = wx * wx + wy * wy + wz * wz
    h2 = 0.25 * (dt * dt) * w2
    if h2 < 0.25e-24:            # |w| dt < 1e-12: no rotation
        return qx, qy, qz, qw
    if h2 < 0.0004:
        # |w| dt / 2 < 0.02 (every realistic substep): Taylor series of sin(h)/h and
        # cos(h); the next terms are below 1e-14 relative here and it is 3x cheaper.
        s = 0.5 * dt * (1.0 - h2 * (1.0 / 6.0 - h2 * (1.0 / 120.0 - h2 * (1.0 / 5040.0))))
        aw = 1.0 - h2 * (0.5 - h2 * (1.0 / 24.0 - h2 * (1.0 / 720.0)))
    else:
        th = np.sqrt(w2) * dt
        h = 0.5 * th
        s = np.sin(h) / th * dt
        aw = np.cos(h)
    ax, ay, az = wx * s, wy * s, wz * s
    # (a) (x) (q)
    rx = aw * qx + ax * qw + ay * qz - az * qy
    ry = aw * qy - ax * qz + ay * qw + az * qx
    rz = aw * qz + ax * qy - ay * qx + az * qw
    rw = aw * qw - ax * qx - ay * qy - az * qz
    e = (rx * rx + ry * ry + rz * rz + rw * rw) - 1.0
    if abs(e) < 1e-6:
        n = 1.0 - e * (0.5 - 0.375 * e)
    else:
        n = 1.0 / np.sqrt(1.0 + e)
    return rx * n, ry * n, rz * n, rw * n


@njit(cache=True, inline="always")
def _integrate1(dt, lin_damp, half_skin2, fb, k, i, pos, vel, quat, omega, mass, inertia, pos_ref,
                pos_o, vel_o, quat_o, omega_o, disp2):
    """element_pass's semi-implicit Euler step of element i, its force and torque fb[k, 0:6]
    (see _integrate4, which does the same four at a time). Returns 1 if not
    disp2[i] <= half_skin2, else 0."""
    m = mass[i]
    fx = fb[k, 0] - lin_damp * m * vel[i, 0]
    fy = fb[k, 1] - lin_damp * m * vel[i, 1]
    fz = fb[k, 2] - lin_damp * m * vel[i, 2]
    im = dt / m
    vx = vel[i, 0] + fx * im
    vy = vel[i, 1] + fy * im
    vz = vel[i, 2] + fz * im
    vel_o[i, 0] = vx
    vel_o[i, 1] = vy
    vel_o[i, 2] = vz
    pos_o[i, 0] = pos[i, 0] + dt * vx
    pos_o[i, 1] = pos[i, 1] + dt * vy
    pos_o[i, 2] = pos[i, 2] + dt * vz
    d2 = _disp2(pos_o, pos_ref, i)
    disp2[i] = d2
    ii = dt / inertia[i]
    wx = omega[i, 0] + fb[k, 3] * ii
    wy = omega[i, 1] + fb[k, 4] * ii
    wz = omega[i, 2] + fb[k, 5] * ii
    omega_o[i, 0] = wx
    omega_o[i, 1] = wy
    omega_o[i, 2] = wz
    _rotate(i, quat, wx, wy, wz, dt, quat_o)
    return 0 if d2 <= half_skin2 else 1     # not (d2 <= ...) also counts NaN


@njit(cache=True, inline="always")
def _rotate(i, quat, wx, wy, wz, dt, quat_o):
    """quat_o[i] = _qintegrate(quat[i], w, dt): element_pass's orientation step (by
    _integrate1, and for the lanes _integrate4 leaves to the scalar code)."""
    q0, q1, q2, q3 = _qintegrate(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], wx, wy, wz, dt)
    quat_o[i, 0] = q0
    quat_o[i, 1] = q1
    quat_o[i, 2] = q2
    quat_o[i, 3] = q3


@njit(cache=True, inline="always")
def _disp2(pos, pos_ref, i):
    """|x_i - pos_ref_i|^2 (m^2): an element's displacement since its candidate row was built."""
    return ((pos[i, 0] - pos_ref[i, 0]) ** 2 + (pos[i, 1] - pos_ref[i, 1]) ** 2
            + (pos[i, 2] - pos_ref[i, 2]) ** 2)


@njit(cache=True, inline="always")
def _cross_fma(ax, ay, az, bx, by, bz):
    """a x b with the first product of each component fused: fma(a_i, b_j, -(a_j b_i)),
    the rounding of intrinsics._vcross."""
    return fma(ay, bz, -(az * by)), fma(az, bx, -(ax * bz)), fma(ax, by, -(ay * bx))


@njit(cache=True, inline="always")
def spring_energy_sample(e_prev, e_now):
    """A spring's share of W_I (eq. 3) at a substep (J): sqrt(e_prev e_now), the geometric
    mean of its energy k_p/2 |dx|^2 now (e_now) and at the substep before (e_prev; < 0 when
    there is none: then e_now).

    Why not e_now alone: for linear springs semi-implicit Euler conserves
    1/2 v^T M v + 1/2 x_(n-1)^T K x_n, not 1/2 x_n^T K x_n. Sampled at x_n, the energy of a
    mode of frequency w peaks at 1 / (1 - (w dt / 2)^2) times the energy it holds (about
    +16 % for the top mode of the paper's wall at its dt), so the fracture test R_max < r (eq. 4) fired
    more often the larger the step: wall_ball's fractured elements 24 / 32 / 43 at 0.5 / 1 /
    1.5 x its dt (10-run ensembles, docs/sleeping.md). k_p/2 |dx_(n-1)| |dx_n| is the spring's
    share of the conserved energy (up to the angle between dx_(n-1) and dx_n); with it the
    same ensembles give 20 / 22 / 26 and the scene's step passes its half-step check."""
    if e_prev < 0.0:
        return e_now
    return np.sqrt(e_prev * e_now)


@njit(cache=True)
def spring_row1(s, pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row):
    """The pore-spring law of spring s = (a, b) = ends[s] (Sect. 3.1.2, eq. 3), its scalar
    reference: writes the spring's row sp_row[s] (columns 0-2 the force on end a, N;
    3 its share of W_I, spring_energy_sample of the energy column 7 held (the last
    substep's) and the energy now, J; 4-6 the torque on each end, N m; 7 the energy
    k_p/2 |dx|^2 now, J) and returns (breaks, |dx|^2, q_a . q_b sign-aligned).
    intrinsics._spring_rows4 computes the same for four springs at once, bit for bit
    (test/core/test_edem_reference.py).

    Co-rotation: dx = (x_b - x_a) - R_m d0, d0 = geom[s, 0:3] the rest offset in the
    pair's mean frame at creation, R_m the rotation of q_m = q_a + q_b (q_b sign-aligned
    with q_a), applied without normalising: R_m d0 = v + c (w p + u x p), p = u x v,
    c = 2 / |q_m|^2. Force on a: F = k_p dx + eta_p D, D = (v_b - v_a) - w_m x (x_b - x_a),
    w_m = (w_a + w_b) / 2; on b: -F; both at the bond midpoint, torque
    (x_b - x_a) / 2 x F on each. Breaks (an intact spring): |dx|^2 > geom[s, 3] (cause 1)
    or q_a . q_b < cos(break_angle / 2) (cause 2). k_p, eta_p, cos(break_angle / 2) are
    obj_const[obj[a], 0:3]. A spring not intact: row 0; one that breaks: its energy,
    force and torque 0."""
    a = ends[s, 0]
    b = ends[s, 1]
    o = obj[a]
    qax, qay, qaz, qaw = quat[a, 0], quat[a, 1], quat[a, 2], quat[a, 3]
    qbx, qby, qbz, qbw = quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3]
    dot = fma(qaw, qbw, fma(qaz, qbz, fma(qax, qbx, qay * qby)))
    if dot < 0.0:
        qbx, qby, qbz, qbw, dot = -qbx, -qby, -qbz, -qbw, -dot
    mx, my, mz, mw = qax + qbx, qay + qby, qaz + qbz, qaw + qbw
    c = 2.0 / fma(mw, mw, fma(mz, mz, fma(mx, mx, my * my)))
    vx, vy, vz, lim2 = geom[s, 0], geom[s, 1], geom[s, 2], geom[s, 3]
    px, py, pz = _cross_fma(mx, my, mz, vx, vy, vz)
    cx, cy, cz = _cross_fma(mx, my, mz, px, py, pz)
    r0x = fma(c, fma(mw, px, cx), vx)
    r0y = fma(c, fma(mw, py, cy), vy)
    r0z = fma(c, fma(mw, pz, cz), vz)
    lx, ly, lz = pos[b, 0] - pos[a, 0], pos[b, 1] - pos[a, 1], pos[b, 2] - pos[a, 2]
    dx, dy, dz = lx - r0x, ly - r0y, lz - r0z
    d2 = fma(dz, dz, fma(dx, dx, dy * dy))
    kp, ep, cos_half = obj_const[o, 0], obj_const[o, 1], obj_const[o, 2]
    e = (0.5 * kp) * d2
    rx, ry, rz = _cross_fma(0.5 * (omega[a, 0] + omega[b, 0]), 0.5 * (omega[a, 1] + omega[b, 1]),
                            0.5 * (omega[a, 2] + omega[b, 2]), lx, ly, lz)
    fx = fma(kp, dx, ep * ((vel[b, 0] - vel[a, 0]) - rx))
    fy = fma(kp, dy, ep * ((vel[b, 1] - vel[a, 1]) - ry))
    fz = fma(kp, dz, ep * ((vel[b, 2] - vel[a, 2]) - rz))
    tx, ty, tz = _cross_fma(0.5 * lx, 0.5 * ly, 0.5 * lz, fx, fy, fz)
    ok = intact[s] != 0
    brk = ok and (d2 > lim2 or dot < cos_half)
    if not (ok and not brk):
        fx, fy, fz, tx, ty, tz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    share = spring_energy_sample(sp_row[s, 7], e)
    sp_row[s, 0] = fx
    sp_row[s, 1] = fy
    sp_row[s, 2] = fz
    sp_row[s, 3] = share if ok else 0.0
    sp_row[s, 4] = tx
    sp_row[s, 5] = ty
    sp_row[s, 6] = tz
    sp_row[s, 7] = e if ok else 0.0
    return brk, d2, dot


@njit(cache=True)
def gather_rows1(sp_row, sp_code, q0, q1, fx, fy, fz, tx, ty, tz):
    """An element's side of its pore springs, the scalar reference of
    intrinsics._gather_rows (bit for bit): over its CSR slots q0 <= q < q1, in order,
    spring s = sp_code[q] >> 1 adds its row's force (negated on end b, sp_code[q] & 1)
    onto (fx, fy, fz), its energy onto W_I (from 0: eq. 3) and its torque onto
    (tx, ty, tz). Returns (fx, fy, fz, W_I, tx, ty, tz)."""
    w = 0.0
    for q in range(q0, q1):
        c = sp_code[q]
        s = c >> 1
        if c & 1:
            fx += -sp_row[s, 0]
            fy += -sp_row[s, 1]
            fz += -sp_row[s, 2]
        else:
            fx += sp_row[s, 0]
            fy += sp_row[s, 1]
            fz += sp_row[s, 2]
        w += sp_row[s, 3]
        tx += sp_row[s, 4]
        ty += sp_row[s, 5]
        tz += sp_row[s, 6]
    return fx, fy, fz, w, tx, ty, tz


@njit(cache=True, inline="always")
def _mix(a, b):
    """Pair value of two per-object constants: harmonic mean (= a when a == b)."""
    if a + b <= 0.0:
        return 0.0
    return 2.0 * a * b / (a + b)


@njit(cache=True, inline="always")
def _contact_general(nx, ny, nz, delta, lix, liy, liz, ljx, ljy, ljz,
                     vix, viy, viz, wix, wiy, wiz, vjx, vjy, vjz, wjx, wjy, wjz, k, en, et):
    """Linear spring + normal dashpot + tangential dashpot (Sect. 3.1.2).

    n: unit normal from body i towards body j; delta > 0: overlap (m); li / lj: lever
    arms from the centres of i and j to the common contact point. Returns the force on i
    and the torques on i and on j (j receives -F at the same point, so linear and angular
    momentum are conserved exactly).
    """
    cx, cy, cz = _cross(wix, wiy, wiz, lix, liy, liz)
    dx, dy, dz = _cross(wjx, wjy, wjz, ljx, ljy, ljz)
    rvx = vjx + dx - vix - cx
    rvy = vjy + dy - viy - cy
    rvz = vjz + dz - viz - cz
    vn = rvx * nx + rvy * ny + rvz * nz
    fn = -k * delta + en * vn
    fx = fn * nx + et * (rvx - vn * nx)
    fy = fn * ny + et * (rvy - vn * ny)
    fz = fn * nz + et * (rvz - vn * nz)
    tix, tiy, tiz = _cross(lix, liy, liz, fx, fy, fz)
    tjx, tjy, tjz = _cross(ljx, ljy, ljz, -fx, -fy, -fz)
    return fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz


@njit(cache=True, inline="always")
def fracture_radius(w, m, c_b):
    """Eq. (4), R_max = (C_B / (W_I / m))^2 (m), of an element of mass m (kg) with fracture
    energy w = W_I > 0 (J; per unit mass, as core.laws takes it) and Bond constant c_b
    (J kg^-1 m^0.5): the @njit twin of core.laws.bond_r_max(w / m, c_b), tested equal
    to it. The element fractures when R_max < its radius."""
    return (c_b / (w / m)) ** 2
