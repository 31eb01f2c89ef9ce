"""Contacts of elements with large (rigid) bodies and with static polygons: the
geometry (sphere-sphere, sphere-box, box corners in a box or below a polygon, sphere
against a convex polygon), each giving its point contact to laws._contact_general.
The element pass and the large pass call the same functions for the two sides of a
contact, so the reaction is the exact negative."""

from __future__ import annotations

import numpy as np
from numba import njit

from .laws import _contact_general, _cross, _mix, _qrot, _qrot_inv
from .materials import ETA_CN, ETA_CT, K_CN

# large body kinds
LARGE_SPHERE = 0
LARGE_BOX = 1


@njit(cache=True, inline="always")
def _contact_spheres(i, j, pos, vel, omega, radius, k, en, et):
    """Contact of spheres i, j. Returns (hit, F on i, torque on i, torque on j)."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    rs = radius[i] + radius[j]
    d2 = dx * dx + dy * dy + dz * dz
    if d2 >= rs * rs:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    d = np.sqrt(d2)
    if d > 0.0:
        nx, ny, nz = dx / d, dy / d, dz / d
    else:
        nx, ny, nz = 0.0, 0.0, 1.0 if i < j else -1.0
    delta = rs - d
    li = radius[i] - 0.5 * delta
    lj = -(radius[j] - 0.5 * delta)
    r = _contact_general(nx, ny, nz, delta, li * nx, li * ny, li * nz, lj * nx, lj * ny, lj * nz,
                         vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                         vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
    return True, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]


@njit(cache=True, inline="always")
def _contact_sphere_box(i, j, hx, hy, hz, pos, vel, quat, omega, radius, k, en, et):
    """Sphere i against oriented box j (half extents h). Same returns as _contact_spheres."""
    qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    px, py, pz = _qrot_inv(qx, qy, qz, qw, pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2])
    r = radius[i]
    inside = abs(px) <= hx and abs(py) <= hy and abs(pz) <= hz
    if not inside:
        sx = min(max(px, -hx), hx)
        sy = min(max(py, -hy), hy)
        sz = min(max(pz, -hz), hz)
        ex, ey, ez = sx - px, sy - py, sz - pz
        d2 = ex * ex + ey * ey + ez * ez
        if d2 >= r * r:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        d = np.sqrt(d2)
        lnx, lny, lnz = ex / d, ey / d, ez / d
        delta = r - d
    else:
        gx, gy, gz = hx - abs(px), hy - abs(py), hz - abs(pz)
        sx, sy, sz = px, py, pz
        lnx, lny, lnz = 0.0, 0.0, 0.0
        if gx <= gy and gx <= gz:
            sgn = 1.0 if px >= 0 else -1.0
            sx = sgn * hx
            lnx = -sgn
            delta = r + gx
        elif gy <= gz:
            sgn = 1.0 if py >= 0 else -1.0
            sy = sgn * hy
            lny = -sgn
            delta = r + gy
        else:
            sgn = 1.0 if pz >= 0 else -1.0
            sz = sgn * hz
            lnz = -sgn
            delta = r + gz
    nx, ny, nz = _qrot(qx, qy, qz, qw, lnx, lny, lnz)
    cx, cy, cz = _qrot(qx, qy, qz, qw, sx, sy, sz)  # contact point relative to box centre
    lix = cx + pos[j, 0] - pos[i, 0]
    liy = cy + pos[j, 1] - pos[i, 1]
    liz = cz + pos[j, 2] - pos[i, 2]
    res = _contact_general(nx, ny, nz, delta, lix, liy, liz, cx, cy, cz,
                           vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                           vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
    return True, res[0], res[1], res[2], res[3], res[4], res[5], res[6], res[7], res[8]


@njit(cache=True, inline="always")
def _contact_large(i, j, bb, oi, oj, mat, large_kind, large_half, pos, vel, quat, omega, radius):
    """Contact of small element i (object oi) with large body bb = element j (object oj):
    the pair's mixed constants, then the sphere or box law by the body's kind. The
    element pass (force on i) and the large pass (the reaction on j) both call this, so
    the two sides of a contact come from one computation of the same law."""
    k = _mix(mat[oi, K_CN], mat[oj, K_CN])
    en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
    et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
    if large_kind[bb] == LARGE_SPHERE:
        return _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
    return _contact_sphere_box(i, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                               pos, vel, quat, omega, radius, k, en, et)


@njit(cache=True, inline="always")
def _in_polygon(qx, qy, qz, p, poly_n, poly_ptr, poly_verts):
    """Is the point q (in the plane of convex polygon p) inside it?"""
    nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
    a = poly_ptr[p]
    b = poly_ptr[p + 1]
    for e in range(a, b):
        f = e + 1 if e + 1 < b else a
        ex = poly_verts[f, 0] - poly_verts[e, 0]
        ey = poly_verts[f, 1] - poly_verts[e, 1]
        ez = poly_verts[f, 2] - poly_verts[e, 2]
        # inward edge normal = n x e (polygon counter-clockwise seen from +n)
        mx, my, mz = _cross(nx, ny, nz, ex, ey, ez)
        if (qx - poly_verts[e, 0]) * mx + (qy - poly_verts[e, 1]) * my + (qz - poly_verts[e, 2]) * mz < 0.0:
            return False
    return True


@njit(cache=True, inline="always")
def _point_polygon(px, py, pz, r, p, poly_n, poly_d, poly_ptr, poly_verts):
    """Sphere (centre p, radius r) against convex polygon p. Returns (hit, n towards the
    polygon, overlap, contact point). The polygon is one-sided: centres more than r
    behind its plane do not touch it."""
    nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
    s = px * nx + py * ny + pz * nz - poly_d[p]
    if s >= r or s <= -r:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    qx, qy, qz = px - s * nx, py - s * ny, pz - s * nz
    a = poly_ptr[p]
    b = poly_ptr[p + 1]
    inside = _in_polygon(qx, qy, qz, p, poly_n, poly_ptr, poly_verts)
    if inside:
        return True, -nx, -ny, -nz, r - s, qx, qy, qz
    if s <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    best = 1e300
    bx, by, bz = 0.0, 0.0, 0.0
    for e in range(a, b):
        f = e + 1 if e + 1 < b else a
        ax, ay, az = poly_verts[e, 0], poly_verts[e, 1], poly_verts[e, 2]
        ex, ey, ez = poly_verts[f, 0] - ax, poly_verts[f, 1] - ay, poly_verts[f, 2] - az
        l2 = ex * ex + ey * ey + ez * ez
        t = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / l2 if l2 > 0 else 0.0
        t = min(max(t, 0.0), 1.0)
        cx, cy, cz = ax + t * ex, ay + t * ey, az + t * ez
        d2 = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
        if d2 < best:
            best = d2
            bx, by, bz = cx, cy, cz
    if best >= r * r:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    d = np.sqrt(best)
    return True, (bx - px) / d, (by - py) / d, (bz - pz) / d, r - d, bx, by, bz


@njit(cache=True, inline="always")
def _polygons_on_sphere(i, r, pos, vel, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat,
                        fx, fy, fz, tx, ty, tz):
    """(fx, fy, fz, tx, ty, tz) plus the contact force and torque of each floor / wall
    polygon on sphere i of radius r, added in polygon order (each polygon's own k_n,
    eta_n, eta_t from poly_mat (P, 3); the polygon does not move). The element pass
    (small elements) and the large pass (large spheres) both add theirs through this."""
    for p in range(poly_d.shape[0]):
        hit, nx, ny, nz, delta, qx, qy, qz = _point_polygon(pos[i, 0], pos[i, 1], pos[i, 2], r, p,
                                                            poly_n, poly_d, poly_ptr, poly_verts)
        if hit:
            li = r - 0.5 * delta
            r2 = _contact_general(nx, ny, nz, delta, li * nx, li * ny, li * nz, 0.0, 0.0, 0.0,
                                  vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                  poly_mat[p, 0], poly_mat[p, 1], poly_mat[p, 2])
            fx += r2[0]
            fy += r2[1]
            fz += r2[2]
            tx += r2[3]
            ty += r2[4]
            tz += r2[5]
    return fx, fy, fz, tx, ty, tz


@njit(cache=True)
def _box_corners_in_box(i, j, hi, hj, pos, vel, quat, omega, k, en, et):
    """Corners of oriented box i that lie inside oriented box j (half extents hi, hj (3,)):
    each is a point contact along the normal of j's face nearest to it, depth = its
    distance to that face. Returns (F on i, torque on i, torque on j) summed over corners.
    Corner-face contacts only: two boxes meeting edge on edge (no corner inside the other)
    pass through each other; impactors and falling boxes meet corner or face first."""
    fx = fy = fz = tix = tiy = tiz = tjx = tjy = tjz = 0.0
    ax, ay, az, aw = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    bx, by, bz, bw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    for c in range(8):
        lx = hi[0] if (c & 1) else -hi[0]
        ly = hi[1] if (c & 2) else -hi[1]
        lz = hi[2] if (c & 4) else -hi[2]
        ox, oy, oz = _qrot(ax, ay, az, aw, lx, ly, lz)          # corner - centre of i
        px = pos[i, 0] + ox - pos[j, 0]
        py = pos[i, 1] + oy - pos[j, 1]
        pz = pos[i, 2] + oz - pos[j, 2]                          # corner - centre of j
        ux, uy, uz = _qrot_inv(bx, by, bz, bw, px, py, pz)       # in j's axes
        gx = hj[0] - abs(ux)
        gy = hj[1] - abs(uy)
        gz = hj[2] - abs(uz)
        if gx <= 0.0 or gy <= 0.0 or gz <= 0.0:
            continue
        mx, my, mz = 0.0, 0.0, 0.0
        if gx <= gy and gx <= gz:
            mx = 1.0 if ux >= 0 else -1.0
            d = gx
        elif gy <= gz:
            my = 1.0 if uy >= 0 else -1.0
            d = gy
        else:
            mz = 1.0 if uz >= 0 else -1.0
            d = gz
        nx, ny, nz = _qrot(bx, by, bz, bw, -mx, -my, -mz)       # from i towards j
        r = _contact_general(nx, ny, nz, d, ox, oy, oz, px, py, pz,
                             vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                             vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
        fx += r[0]
        fy += r[1]
        fz += r[2]
        tix += r[3]
        tiy += r[4]
        tiz += r[5]
        tjx += r[6]
        tjy += r[7]
        tjz += r[8]
    return fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz


@njit(cache=True)
def _box_corner_floor(bb, j, hx, hy, hz, pos, vel, quat, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat):
    fx = fy = fz = tx = ty = tz = 0.0
    qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    for c in range(8):
        lx = hx if (c & 1) else -hx
        ly = hy if (c & 2) else -hy
        lz = hz if (c & 4) else -hz
        ox, oy, oz = _qrot(qx, qy, qz, qw, lx, ly, lz)
        px, py, pz = pos[j, 0] + ox, pos[j, 1] + oy, pos[j, 2] + oz
        for p in range(poly_d.shape[0]):
            # a corner is a sphere of radius 0: penetration depth below the plane
            nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
            s = px * nx + py * ny + pz * nz - poly_d[p]
            if s >= 0.0 or s < -(hx + hy + hz):
                continue
            if not _in_polygon(px - s * nx, py - s * ny, pz - s * nz, p, poly_n, poly_ptr, poly_verts):
                continue
            r = _contact_general(-nx, -ny, -nz, -s, ox, oy, oz, 0.0, 0.0, 0.0,
                                 vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2],
                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, poly_mat[p, 0], poly_mat[p, 1], poly_mat[p, 2])
            fx += r[0]
            fy += r[1]
            fz += r[2]
            tx += r[3]
            ty += r[4]
            tz += r[5]
    return fx, fy, fz, tx, ty, tz
