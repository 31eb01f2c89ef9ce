"""numba kernels of the debris particle simulation (no Python objects inside)."""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True, fastmath=False)
def step_particles(n, parts, dt, world, floor):
    """Advance n live particles by dt (s, in place).

    parts = (pos, vel, quat, omega, drag_lin, drag_quad, sleeping, rest_time, age): the
    particle arrays of state.DebrisState (pos, vel, omega (N, 3) m, m/s, rad/s; quat (N, 4)
    x y z w; drag coefficients (N,) 1/s and 1/m; sleeping (N,) uint8; rest_time, age (N,)
    s). world = (gx, gy, gz, drag_on, floor_n, floor_d): gravity (m/s^2), air drag on, the
    floor planes n.x >= d (floor_n (P, 3) unit normals, floor_d (P,) m). floor =
    (restitution, friction, sleep_speed, sleep_time, contact_eps, spin_damping), as
    DebrisParams.

    Per particle, in order: gravity and air drag, semi-implicit in the drag
    (v' = (v + g dt) / (1 + (k_lin + k_quad |v|) dt): stable for any dt and exact
    terminal velocity); position update x += v' dt; floor planes n.x >= d
    (push back, normal restitution, Coulomb friction on the tangential part; an
    approach slower than 2 |g| dt is a resting contact and does not bounce);
    sleep after ``sleep_time`` seconds in floor contact below ``sleep_speed``;
    orientation integrated from the angular velocity.  Sleeping particles are
    not moved (the floors are static, nothing wakes them).
    """
    pos, vel, quat, omega, drag_lin, drag_quad, sleeping, rest_time, age = parts
    gx, gy, gz, drag_on, floor_n, floor_d = world
    restitution, friction, sleep_speed, sleep_time, contact_eps, spin_damping = floor
    g_abs = math.sqrt(gx * gx + gy * gy + gz * gz)
    rest_vn = 2.0 * g_abs * dt
    n_planes = floor_n.shape[0]
    for p in prange(n):
        age[p] += dt
        if sleeping[p] != 0:
            continue
        vx = vel[p, 0] + gx * dt
        vy = vel[p, 1] + gy * dt
        vz = vel[p, 2] + gz * dt
        if drag_on:
            sp = math.sqrt(vel[p, 0] ** 2 + vel[p, 1] ** 2 + vel[p, 2] ** 2)
            f = 1.0 / (1.0 + (drag_lin[p] + drag_quad[p] * sp) * dt)
            vx *= f
            vy *= f
            vz *= f
        x = pos[p, 0] + vx * dt
        y = pos[p, 1] + vy * dt
        z = pos[p, 2] + vz * dt
        contact = False
        for k in range(n_planes):
            nx = floor_n[k, 0]
            ny = floor_n[k, 1]
            nz = floor_n[k, 2]
            s = nx * x + ny * y + nz * z - floor_d[k]
            if s < contact_eps:
                contact = True
            if s < 0.0:
                x -= s * nx
                y -= s * ny
                z -= s * nz
                vn = vx * nx + vy * ny + vz * nz
                if vn < 0.0:
                    tx = vx - vn * nx
                    ty = vy - vn * ny
                    tz = vz - vn * nz
                    e = restitution if -vn > rest_vn else 0.0
                    dvn = -(1.0 + e) * vn
                    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
                    scale = 0.0
                    if vt > 0.0:
                        scale = 1.0 - friction * dvn / vt
                        if scale < 0.0:
                            scale = 0.0
                    vx = tx * scale - e * vn * nx
                    vy = ty * scale - e * vn * ny
                    vz = tz * scale - e * vn * nz
                    for c in range(3):
                        omega[p, c] *= spin_damping
        pos[p, 0] = x
        pos[p, 1] = y
        pos[p, 2] = z
        vel[p, 0] = vx
        vel[p, 1] = vy
        vel[p, 2] = vz
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if contact and speed < sleep_speed:
            rest_time[p] += dt
            if rest_time[p] >= sleep_time:
                sleeping[p] = 1
                vel[p, 0] = 0.0
                vel[p, 1] = 0.0
                vel[p, 2] = 0.0
                omega[p, 0] = 0.0
                omega[p, 1] = 0.0
                omega[p, 2] = 0.0
                continue
        else:
            rest_time[p] = 0.0
        # orientation: q <- exp(omega dt / 2) * q (world-frame angular velocity)
        wx = omega[p, 0]
        wy = omega[p, 1]
        wz = omega[p, 2]
        wl = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wl > 0.0:
            h = 0.5 * wl * dt
            sh = math.sin(h) / wl
            ax = wx * sh
            ay = wy * sh
            az = wz * sh
            aw = math.cos(h)
            qx = quat[p, 0]
            qy = quat[p, 1]
            qz = quat[p, 2]
            qw = quat[p, 3]
            rx = aw * qx + ax * qw + ay * qz - az * qy
            ry = aw * qy - ax * qz + ay * qw + az * qx
            rz = aw * qz + ax * qy - ay * qx + az * qw
            rw = aw * qw - ax * qx - ay * qy - az * qz
            inv = 1.0 / math.sqrt(rx * rx + ry * ry + rz * rz + rw * rw)
            quat[p, 0] = rx * inv
            quat[p, 1] = ry * inv
            quat[p, 2] = rz * inv
            quat[p, 3] = rw * inv


@njit(cache=True)
def rotate_by_quaternions(q, v, owner, out):
    """out[k] = rotate(q[owner[k]], v[k]) for quaternions x y z w."""
    for k in range(v.shape[0]):
        o = owner[k]
        qx = q[o, 0]
        qy = q[o, 1]
        qz = q[o, 2]
        qw = q[o, 3]
        vx = v[k, 0]
        vy = v[k, 1]
        vz = v[k, 2]
        # t = 2 q_vec x v ; v' = v + w t + q_vec x t
        tx = 2.0 * (qy * vz - qz * vy)
        ty = 2.0 * (qz * vx - qx * vz)
        tz = 2.0 * (qx * vy - qy * vx)
        out[k, 0] = vx + qw * tx + (qy * tz - qz * ty)
        out[k, 1] = vy + qw * ty + (qz * tx - qx * tz)
        out[k, 2] = vz + qw * tz + (qx * ty - qy * tx)
