"""numba kernels of the dust fluid on a MAC grid (arrays C-ordered (z, y, x)).

u: (nz, ny, nx+1) x-velocity on x-faces; v: (nz, ny+1, nx); w: (nz+1, ny, nx);
scalars (nz, ny, nx) at cell centres.  Positions inside kernels are in cell
units with cell (i, j, k) spanning [i, i+1) etc.; h is applied by the caller
through dt/h.  Grid arrays are float32 and the arithmetic on them is float32
(``F32`` constants: a float64 literal promotes the whole expression); the
pressure transforms and the tridiagonal solve run in float64.  Kernels take
arrays and scalars only, write into caller-owned buffers (no allocation per
step except a few row buffers per slab) and run in parallel over z-slabs
(``prange``); a parallel launch costs ~25 us on 2 threads, so passes that can
share a loop do (``after_projection``, ``divergence_transform_xy``,
``advect_detail``, ``add_cell_force_to_faces`` with the buoyancy).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


F32 = np.float32


@njit(cache=True, fastmath=True, error_model="numpy")
def _clampf(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _cell_weights(x, y, z, nx, ny, nz):
    """Clamped trilinear base index and fractions for an (nz, ny, nx) array at continuous
    index (x, y, z); float32 arithmetic throughout (float64 promotion cost ~20 %)."""
    x = min(max(F32(x), F32(0.0)), F32(nx - 1))
    y = min(max(F32(y), F32(0.0)), F32(ny - 1))
    z = min(max(F32(z), F32(0.0)), F32(nz - 1))
    i0 = min(np.int32(x), np.int32(nx - 2))
    j0 = min(np.int32(y), np.int32(ny - 2))
    k0 = min(np.int32(z), np.int32(nz - 2))
    return i0, j0, k0, x - F32(i0), y - F32(j0), z - F32(k0)


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _lerp3(f, i0, j0, k0, fx, fy, fz):
    """Trilinear interpolation of f (float32 arithmetic) with ``_cell_weights``' output."""
    c00 = f[k0, j0, i0] + fx * (f[k0, j0, i0 + 1] - f[k0, j0, i0])
    c10 = f[k0, j0 + 1, i0] + fx * (f[k0, j0 + 1, i0 + 1] - f[k0, j0 + 1, i0])
    c01 = f[k0 + 1, j0, i0] + fx * (f[k0 + 1, j0, i0 + 1] - f[k0 + 1, j0, i0])
    c11 = f[k0 + 1, j0 + 1, i0] + fx * (f[k0 + 1, j0 + 1, i0 + 1] - f[k0 + 1, j0 + 1, i0])
    c0 = c00 + fy * (c10 - c00)
    c1 = c01 + fy * (c11 - c01)
    return c0 + fz * (c1 - c0)


def advect_velocity(u, v, w, u_out, v_out, w_out, s):
    """Semi-Lagrangian self-advection of the MAC velocity; s = dt / h (velocities in m/s).

    Euler backtrace x - s u(x) from each face centre (in the face array's own
    index space, where the face (i, j, k) sits at integer coordinates), trilinear
    sampling with clamping (outside values are the nearest boundary values).
    One parallel loop over z-slabs (``advect_velocity_fused``).
    """
    advect_velocity_fused(u, v, w, u_out, v_out, w_out, F32(s))


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def cell_velocity(u, v, w, uc, vc, wc):
    """Cell-centred velocity (mean of the two faces per axis)."""
    nz, ny, nx = uc.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(nx):
                uc[k, j, i] = F32(0.5) * (u[k, j, i] + u[k, j, i + 1])
                vc[k, j, i] = F32(0.5) * (v[k, j, i] + v[k, j + 1, i])
                wc[k, j, i] = F32(0.5) * (w[k, j, i] + w[k + 1, j, i])


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def departure_points(uc, vc, wc, s, w_extra, px, py, pz):
    """Semi-Lagrangian departure points of the cell centres, in cell-index coordinates.

    uc, vc, wc: cell-centred velocity (``cell_velocity``), m/s; s = dt / h; an
    extra vertical velocity w_extra (m/s) is added.  Backtrace: RK2 midpoint.
    The Euler backtrace of Crane et al. is not volume preserving: in a rotation
    its departure map has Jacobian 1 + (omega dt)^2, and the advected mass decays
    by that factor every step; RK2 leaves an O((omega dt)^4) error.
    Split from the sampling so both loops vectorise (one fused loop with a
    per-field inner loop ran 3-5x slower).
    """
    nz, ny, nx = uc.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(nx):
                hs = F32(0.5) * s
                mx = F32(i) - hs * uc[k, j, i]
                my = F32(j) - hs * vc[k, j, i]
                mz = F32(k) - hs * (wc[k, j, i] + w_extra)
                i0, j0, k0, fx, fy, fz = _cell_weights(mx, my, mz, nx, ny, nz)
                px[k, j, i] = F32(i) - s * _lerp3(uc, i0, j0, k0, fx, fy, fz)
                py[k, j, i] = F32(j) - s * _lerp3(vc, i0, j0, k0, fx, fy, fz)
                pz[k, j, i] = F32(k) - s * (_lerp3(wc, i0, j0, k0, fx, fy, fz) + w_extra)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def sample_at(q, px, py, pz, out, zero_outside):
    """out = q trilinearly sampled at the departure points (clamped to the grid).

    zero_outside: points outside the grid read 0 (clean air flowing in through
    open boundaries) instead of the nearest boundary value."""
    nz, ny, nx = q.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(nx):
                x = px[k, j, i]
                y = py[k, j, i]
                z = pz[k, j, i]
                a0, b0, c0, gx, gy, gz = _cell_weights(x, y, z, nx, ny, nz)
                val = _lerp3(q, a0, b0, c0, gx, gy, gz)
                if zero_outside:
                    inside = (x >= -0.5) & (y >= -0.5) & (z >= -0.5) & (x <= nx - 0.5) & (y <= ny - 0.5) & (z <= nz - 0.5)
                    val = val if inside else 0.0
                out[k, j, i] = val


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def maccormack_correct(q, q_fwd, q_back, px, py, pz, out):
    """MacCormack (Selle et al. 2008): out = fwd + (q - back) / 2, clamped to the
    min/max of the 8 values the forward step interpolated from (keeps it stable)."""
    nz, ny, nx = q.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(nx):
                i0, j0, k0, fx, fy, fz = _cell_weights(px[k, j, i], py[k, j, i], pz[k, j, i], nx, ny, nz)
                lo = q[k0, j0, i0]
                hi = lo
                for dk in range(2):
                    for dj in range(2):
                        for di in range(2):
                            val = q[k0 + dk, j0 + dj, i0 + di]
                            lo = min(lo, val)
                            hi = max(hi, val)
                r = q_fwd[k, j, i] + 0.5 * (q[k, j, i] - q_back[k, j, i])
                out[k, j, i] = _clampf(r, lo, hi)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def divergence(u, v, w, inv_h, div):
    nz, ny, nx = div.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(nx):
                div[k, j, i] = (u[k, j, i + 1] - u[k, j, i] + v[k, j + 1, i] - v[k, j, i]
                                + w[k + 1, j, i] - w[k, j, i]) * inv_h


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def subtract_gradient(u, v, w, phi, inv_h, open_x, open_y, open_z_top):
    """u -= grad(phi) on interior faces and on open boundary faces (ghost phi = -phi:
    phi = 0 on the open face); closed faces and the floor keep their value."""
    nz, ny, nx = phi.shape
    for k in prange(nz):
        for j in range(ny):
            for i in range(1, nx):
                u[k, j, i] -= (phi[k, j, i] - phi[k, j, i - 1]) * inv_h
            if open_x:
                u[k, j, 0] -= (2.0 * phi[k, j, 0]) * inv_h
                u[k, j, nx] -= (-2.0 * phi[k, j, nx - 1]) * inv_h
        for j in range(1, ny):
            for i in range(nx):
                v[k, j, i] -= (phi[k, j, i] - phi[k, j - 1, i]) * inv_h
        if open_y:
            for i in range(nx):
                v[k, 0, i] -= (2.0 * phi[k, 0, i]) * inv_h
                v[k, ny, i] -= (-2.0 * phi[k, ny - 1, i]) * inv_h
        if k > 0:
            for j in range(ny):
                for i in range(nx):
                    w[k, j, i] -= (phi[k, j, i] - phi[k - 1, j, i]) * inv_h
    if open_z_top:
        for j in range(ny):
            for i in range(nx):
                w[nz, j, i] -= (-2.0 * phi[nz - 1, j, i]) * inv_h


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def add_buoyancy(w, rho, coef_dt, lim_dt):
    """w += clip(dt * b * rho, -lim_dt, lim_dt) on interior z-faces (rho averaged over the two
    cells; lim_dt = the largest buoyancy acceleration times dt, m/s)."""
    nz1, ny, nx = w.shape
    for k in prange(1, nz1 - 1):
        for j in range(ny):
            for i in range(nx):
                b = coef_dt * F32(0.5) * (rho[k - 1, j, i] + rho[k, j, i])
                w[k, j, i] += min(max(b, -lim_dt), lim_dt)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def vorticity_force(u, v, w, eps_h_dt, inv_h, fx, fy, fz, wx, wy, wz, wmag):
    """Vorticity confinement (Fedkiw et al. 2001): f = eps h (N x omega), N = grad|omega| / |grad|omega||.
    Writes the cell-centred force times dt into fx, fy, fz (scratch wx, wy, wz, wmag).
    Central differences of the cell-centred velocity (one-sided at the walls); float32."""
    nz, ny, nx = fx.shape
    hf = F32(0.5)
    one = F32(1.0)
    for kq in prange(nz):
        k = np.int64(kq)
        kp = min(k + 1, nz - 1)
        km = max(k - 1, 0)
        sk = one / F32(max(kp - km, 1)) * inv_h
        for j in range(ny):
            jp = min(j + 1, ny - 1)
            jm = max(j - 1, 0)
            sj = one / F32(max(jp - jm, 1)) * inv_h
            for i in range(nx):
                ip = min(i + 1, nx - 1)
                im = max(i - 1, 0)
                si = one / F32(max(ip - im, 1)) * inv_h
                dwdy = hf * ((w[k, jp, i] + w[k + 1, jp, i]) - (w[k, jm, i] + w[k + 1, jm, i])) * sj
                dvdz = hf * ((v[kp, j, i] + v[kp, j + 1, i]) - (v[km, j, i] + v[km, j + 1, i])) * sk
                dudz = hf * ((u[kp, j, i] + u[kp, j, i + 1]) - (u[km, j, i] + u[km, j, i + 1])) * sk
                dwdx = hf * ((w[k, j, ip] + w[k + 1, j, ip]) - (w[k, j, im] + w[k + 1, j, im])) * si
                dvdx = hf * ((v[k, j, ip] + v[k, j + 1, ip]) - (v[k, j, im] + v[k, j + 1, im])) * si
                dudy = hf * ((u[k, jp, i] + u[k, jp, i + 1]) - (u[k, jm, i] + u[k, jm, i + 1])) * sj
                a = dwdy - dvdz
                b = dudz - dwdx
                c = dvdx - dudy
                wx[k, j, i] = a
                wy[k, j, i] = b
                wz[k, j, i] = c
                wmag[k, j, i] = math.sqrt(a * a + b * b + c * c)
    tiny = F32(1e-20)
    for kq in prange(nz):
        k = np.int64(kq)
        kp = min(k + 1, nz - 1)
        km = max(k - 1, 0)
        sk = one / F32(max(kp - km, 1))
        for j in range(ny):
            jp = min(j + 1, ny - 1)
            jm = max(j - 1, 0)
            sj = one / F32(max(jp - jm, 1))
            for i in range(nx):
                ip = min(i + 1, nx - 1)
                im = max(i - 1, 0)
                si = one / F32(max(ip - im, 1))
                gx = (wmag[k, j, ip] - wmag[k, j, im]) * si
                gy = (wmag[k, jp, i] - wmag[k, jm, i]) * sj
                gz = (wmag[kp, j, i] - wmag[km, j, i]) * sk
                gl = eps_h_dt / (math.sqrt(gx * gx + gy * gy + gz * gz) + tiny)
                a = wx[k, j, i]
                b = wy[k, j, i]
                c = wz[k, j, i]
                fx[k, j, i] = gl * (gy * c - gz * b)
                fy[k, j, i] = gl * (gz * a - gx * c)
                fz[k, j, i] = gl * (gx * b - gy * a)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def add_cell_force_to_faces(u, v, w, fx, fy, fz, rho, coef_dt, lim_dt):
    """Add a cell-centred velocity increment (fx, fy, fz) to the interior faces (mean of the
    two cells), and the buoyancy dt * b * rho, clipped to +-lim_dt, to the interior z-faces
    (``add_buoyancy``; coef_dt = b * dt, 0 for none)."""
    nz, ny, nx = fx.shape
    hf = F32(0.5)
    for k in prange(nz):
        for j in range(ny):
            for i in range(1, nx):
                u[k, j, i] += hf * (fx[k, j, i - 1] + fx[k, j, i])
        for j in range(1, ny):
            for i in range(nx):
                v[k, j, i] += hf * (fy[k, j - 1, i] + fy[k, j, i])
        if k > 0:
            for j in range(ny):
                for i in range(nx):
                    b = hf * coef_dt * (rho[k - 1, j, i] + rho[k, j, i])
                    w[k, j, i] += hf * (fz[k - 1, j, i] + fz[k, j, i]) + min(max(b, -lim_dt), lim_dt)


@njit(cache=True, fastmath=True, error_model="numpy")
def outflow_mass(u, v, w, rho, s, open_x, open_y, open_z_top):
    """Upwind estimate of the density (x cell volume / h^3) leaving through open faces in one step."""
    nz, ny, nx = rho.shape
    out = 0.0
    for k in range(nz):
        for j in range(ny):
            if open_x:
                out += max(-u[k, j, 0], 0.0) * s * rho[k, j, 0]
                out += max(u[k, j, nx], 0.0) * s * rho[k, j, nx - 1]
        if open_y:
            for i in range(nx):
                out += max(-v[k, 0, i], 0.0) * s * rho[k, 0, i]
                out += max(v[k, ny, i], 0.0) * s * rho[k, ny - 1, i]
    if open_z_top:
        for j in range(ny):
            for i in range(nx):
                out += max(w[nz, j, i], 0.0) * s * rho[nz - 1, j, i]
    return out


@njit(cache=True, fastmath=True, error_model="numpy")
def splat_sources(rho, u, v, w, pos, vel, amount, splat):
    """Add amount[k] (kg/m^3 in one cell) at continuous cell position pos[k] (cell units).

    splat False: all into the containing cell, whose 6 faces take vel[k] (the paper).
    splat True: trilinear weights over the 8 nearest cell centres; each of those cells'
    faces is blended towards vel[k] by weight / max weight.
    """
    nz, ny, nx = rho.shape
    for s_ in range(pos.shape[0]):
        x = pos[s_, 0]
        y = pos[s_, 1]
        z = pos[s_, 2]
        if not splat:
            i = min(max(int(math.floor(x)), 0), nx - 1)
            j = min(max(int(math.floor(y)), 0), ny - 1)
            k = min(max(int(math.floor(z)), 0), nz - 1)
            rho[k, j, i] += amount[s_]
            u[k, j, i] = vel[s_, 0]
            u[k, j, i + 1] = vel[s_, 0]
            v[k, j, i] = vel[s_, 1]
            v[k, j + 1, i] = vel[s_, 1]
            w[k, j, i] = vel[s_, 2]
            w[k + 1, j, i] = vel[s_, 2]
            continue
        cx = _clampf(x - 0.5, 0.0, nx - 1.0)
        cy = _clampf(y - 0.5, 0.0, ny - 1.0)
        cz = _clampf(z - 0.5, 0.0, nz - 1.0)
        i0 = min(int(cx), nx - 2)
        j0 = min(int(cy), ny - 2)
        k0 = min(int(cz), nz - 2)
        fx = cx - i0
        fy = cy - j0
        fz = cz - k0
        wmax = max(fx, 1 - fx) * max(fy, 1 - fy) * max(fz, 1 - fz)
        for dk in range(2):
            for dj in range(2):
                for di in range(2):
                    wt = (fx if di else 1 - fx) * (fy if dj else 1 - fy) * (fz if dk else 1 - fz)
                    if wt <= 0.0:
                        continue
                    i = i0 + di
                    j = j0 + dj
                    k = k0 + dk
                    rho[k, j, i] += amount[s_] * wt
                    a = wt / wmax
                    u[k, j, i] += a * (vel[s_, 0] - u[k, j, i])
                    u[k, j, i + 1] += a * (vel[s_, 0] - u[k, j, i + 1])
                    v[k, j, i] += a * (vel[s_, 1] - v[k, j, i])
                    v[k, j + 1, i] += a * (vel[s_, 1] - v[k, j + 1, i])
                    w[k, j, i] += a * (vel[s_, 2] - w[k, j, i])
                    w[k + 1, j, i] += a * (vel[s_, 2] - w[k + 1, j, i])


# ----------------------------------------------------------------------------- fused / flux-form kernels
FLUX_CFL = 0.99    # 1, largest sum of outgoing Courant numbers of a cell per flux substep (donor-cell: <= 1)
FLUX_CAP = 0.999   # 1, a donor gives at most this fraction of its density per substep (positivity margin)
MIN_COURANT = 1e-6  # 1, floor of a cell's outgoing Courant sum in its cap (keeps the cap finite)
DENSITY_FLOOR = 1e-30  # kg/m^3: the flux update sets smaller densities to 0 and counts them
# (the upwind tails of a front decay geometrically into float32 subnormals, ~100x slower to
# compute with: measured 3x slower flux substeps at 64^3 with 11 % of the dusty cells subnormal)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def advect_velocity_fused(u, v, w, u_out, v_out, w_out, s):
    """``advect_velocity``: one parallel loop over z-slabs, float32 arithmetic."""
    nz, ny, nxp = u.shape
    nx = nxp - 1
    q = F32(0.25)
    for kq in prange(nz + 1):
        k = np.int64(kq)
        fk = F32(k)
        if k < nz:
            for j in range(ny):
                fj = F32(j)
                for i in range(nx + 1):
                    ia = max(i - 1, 0)
                    ib = min(i, nx - 1)
                    vx = u[k, j, i]
                    vy = q * (v[k, j, ia] + v[k, j, ib] + v[k, j + 1, ia] + v[k, j + 1, ib])
                    vz = q * (w[k, j, ia] + w[k, j, ib] + w[k + 1, j, ia] + w[k + 1, j, ib])
                    a0, b0, c0, fx, fy, fz = _cell_weights(F32(i) - s * vx, fj - s * vy, fk - s * vz, nx + 1, ny, nz)
                    u_out[k, j, i] = _lerp3(u, a0, b0, c0, fx, fy, fz)
            for j in range(ny + 1):
                fj = F32(j)
                ja = max(j - 1, 0)
                jb = min(j, ny - 1)
                for i in range(nx):
                    vy = v[k, j, i]
                    vx = q * (u[k, ja, i] + u[k, ja, i + 1] + u[k, jb, i] + u[k, jb, i + 1])
                    vz = q * (w[k, ja, i] + w[k + 1, ja, i] + w[k, jb, i] + w[k + 1, jb, i])
                    a0, b0, c0, fx, fy, fz = _cell_weights(F32(i) - s * vx, fj - s * vy, fk - s * vz, nx, ny + 1, nz)
                    v_out[k, j, i] = _lerp3(v, a0, b0, c0, fx, fy, fz)
        ka = max(k - 1, 0)
        kb = min(k, nz - 1)
        for j in range(ny):
            fj = F32(j)
            for i in range(nx):
                vz = w[k, j, i]
                vx = q * (u[ka, j, i] + u[ka, j, i + 1] + u[kb, j, i] + u[kb, j, i + 1])
                vy = q * (v[ka, j, i] + v[ka, j + 1, i] + v[kb, j, i] + v[kb, j + 1, i])
                a0, b0, c0, fx, fy, fz = _cell_weights(F32(i) - s * vx, fj - s * vy, fk - s * vz, nx, ny, nz + 1)
                w_out[k, j, i] = _lerp3(w, a0, b0, c0, fx, fy, fz)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def after_projection(u, v, w, rho, inv_h, ws, div, speed, uc, vc, wc, occ, slab_max, slab_out):
    """One pass over the projected velocity: div (1/s, ``divergence``) and its max |div|;
    per cell the sum of its outgoing face speeds with the settling speed ws (m/s, downward)
    added to every z-face (speed, m/s; times dt / h: the outgoing Courant sum of the dust
    flux) and its max; the cell-centred velocity (uc, vc, wc, ``cell_velocity``); the row
    occupancy of rho (occ, ``row_occupancy``).  Returns (max |div|, max speed sum).
    slab_max, slab_out: (>= nz,) float64 scratch."""
    nz, ny, nx = div.shape
    hf = F32(0.5)
    z0 = F32(0.0)
    for k in prange(nz):
        m = 0.0
        mo = 0.0
        for j in range(ny):
            any_ = False
            for i in range(nx):
                d = (u[k, j, i + 1] - u[k, j, i] + v[k, j + 1, i] - v[k, j, i]
                     + w[k + 1, j, i] - w[k, j, i]) * inv_h
                div[k, j, i] = d
                m = max(m, abs(d))
                o = (max(u[k, j, i + 1], z0) + max(-u[k, j, i], z0)
                     + max(v[k, j + 1, i], z0) + max(-v[k, j, i], z0)
                     + max(w[k + 1, j, i] - ws, z0) + max(ws - w[k, j, i], z0))
                speed[k, j, i] = o
                mo = max(mo, o)
                uc[k, j, i] = hf * (u[k, j, i] + u[k, j, i + 1])
                vc[k, j, i] = hf * (v[k, j, i] + v[k, j + 1, i])
                wc[k, j, i] = hf * (w[k, j, i] + w[k + 1, j, i])
                any_ |= rho[k, j, i] != z0
            occ[k, j] = 1 if any_ else 0
        slab_max[k] = m
        slab_out[k] = mo
    r = 0.0
    ro = 0.0
    for k in range(nz):
        r = max(r, slab_max[k])
        ro = max(ro, slab_out[k])
    return r, ro


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def settle(rho, c, deposited_per_column):
    """Conservative upwind settling (semi-Lagrangian density path): a fraction c = w_s dt / h
    (<= 1) of each cell moves one cell down; what leaves the bottom cell lands on the floor
    (per column, kg/m^3 * cell).  Parallel over y; z outside the contiguous x loop."""
    nz, ny, nx = rho.shape
    g = 1.0 - c
    for j in prange(ny):
        for i in range(nx):
            deposited_per_column[j, i] += c * rho[0, j, i]
        for k in range(nz - 1):
            for i in range(nx):
                rho[k, j, i] = rho[k, j, i] * g + c * rho[k + 1, j, i]
        for i in range(nx):
            rho[nz - 1, j, i] *= g


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _minmod(a, b):
    """0 if a and b differ in sign, else the one nearer 0 (branch-free, float32)."""
    return F32(0.5) * (math.copysign(F32(1.0), a) + math.copysign(F32(1.0), b)) * min(abs(a), abs(b))


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _cap(r, c_out):
    """Largest face value a donor of density r with outgoing Courant sum c_out may give on every
    outgoing face, FLUX_CAP * r / c_out: then all its outflow together is <= FLUX_CAP * r."""
    return F32(FLUX_CAP) * r / max(c_out, F32(MIN_COURANT))


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _face_flux(c, r_ll, r_l, r_r, r_rr, h_ll, h_rr, cap_l, cap_r):
    """Flux (density * cells) through the face between cells l and r in one substep: Courant
    number c (> 0: from l to r); the donor's value plus its minmod-limited slope times
    (1 - |c|) / 2 (second-order upwind, van Leer / Fromm), at most the donor's cap (``_cap``);
    h_ll, h_rr: 1.0 if the cell beyond the donor exists, else 0.0 (slope 0 for a donor on the
    boundary).  Branch-free: both upwind candidates are formed.  The face value lies in
    [0, 3/2 rho] of the donor (minmod) and below its cap, so a donor whose outgoing Courant sum
    is <= 1 keeps >= (1 - FLUX_CAP) of its density: non-negative by construction."""
    one = F32(1.0)
    hf = F32(0.5)
    cp = max(c, F32(0.0))
    cm = min(c, F32(0.0))
    sl = _minmod(r_r - r_l, r_l - r_ll) * h_ll
    sr = _minmod(r_rr - r_r, r_r - r_l) * h_rr
    return cp * min(r_l + hf * (one - cp) * sl, cap_l) + cm * min(r_r - hf * (one + cm) * sr, cap_r)


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def row_occupancy(rho, occ):
    """occ[k, j] = 1 if the row rho[k, j, :] has a non-zero value, else 0 (uint8)."""
    nz, ny, nx = rho.shape
    for k in prange(nz):
        for j in range(ny):
            any_ = False
            for i in range(nx):
                any_ |= rho[k, j, i] != 0.0
            occ[k, j] = 1 if any_ else 0


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def flux_z_faces(rho, w, s, ws, open_z_top, occ, speed, fz):
    """Face fluxes (density * cells, + upward) of the z-faces for ``flux_update``: fz (nz+1, ny, nx).
    Settling ws (m/s, downward) is added to every z-face; the floor face (k = 0) only lets
    dust settle out; the top face lets it out if open_z_top; inflow brings clean air.
    occ: ``row_occupancy`` of rho; a face between two empty rows carries nothing (its donor,
    whichever it is, is 0 and so is its limited slope) and is set to 0 without computing.
    speed: per cell, the sum of its outgoing face speeds (m/s, ``divergence_max``), for the caps."""
    nz, ny, nx = rho.shape
    for kq in prange(nz + 1):
        k = np.int64(kq)
        if k == 0 or k == nz:
            kc = 0 if k == 0 else nz - 1
            for j in range(ny):
                for i in range(nx):
                    c = s * (w[k, j, i] - ws)
                    if k == 0:
                        fz[k, j, i] = min(c, F32(0.0)) * rho[kc, j, i]
                    else:
                        fz[k, j, i] = max(c, F32(0.0)) * rho[kc, j, i] if open_z_top else F32(0.0)
            continue
        kll = max(k - 2, 0)
        krr = min(k + 1, nz - 1)
        h_ll = F32(1.0) if k >= 2 else F32(0.0)
        h_rr = F32(1.0) if k + 1 <= nz - 1 else F32(0.0)
        for j in range(ny):
            if occ[k - 1, j] == 0 and occ[k, j] == 0:
                for i in range(nx):
                    fz[k, j, i] = 0.0
                continue
            for i in range(nx):
                rl = rho[k - 1, j, i]
                rr = rho[k, j, i]
                fz[k, j, i] = _face_flux(s * (w[k, j, i] - ws), rho[kll, j, i], rl, rr, rho[krr, j, i], h_ll, h_rr,
                                         _cap(rl, s * speed[k - 1, j, i]), _cap(rr, s * speed[k, j, i]))


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def flux_update(rho, out, u, v, fz, s, open_x, open_y, occ, occ_out, speed, deposited_per_column, slab_out,
                slab_flushed):
    """One conservative finite-volume substep of the cell density (kg/m^3) with the MAC face
    velocities u, v (m/s) and the z-face fluxes fz of ``flux_z_faces``; s = dt_sub / h.

    out = rho - (sum of the 6 face fluxes, each computed once: x faces per row, y faces
    carried from row to row, z faces from fz), so the total changes only by what crosses the
    domain faces: outflow through open faces (upwind value of the boundary cell; summed per
    slab into slab_out[k], density * cells; the top face's share is in fz) and settling
    through the floor (added per column to deposited_per_column).  Inflow through open faces
    brings clean air (density 0).  Non-negative if every cell's outgoing Courant sum is
    <= 1 (the face values are capped, ``_face_flux``); the caller substeps to FLUX_CFL < 1.
    speed: per cell, the sum of its outgoing face speeds (m/s).  A uniform density stays
    uniform to s * h * max|div u| per substep (the cap does not bind: face value = rho).
    Results below DENSITY_FLOOR are set to 0; what they held goes to slab_flushed[k].
    occ: ``row_occupancy`` of rho; a row whose own and 4 neighbouring rows (y +-1, z +-1) are
    empty receives nothing and is written as zeros without computing (the same result);
    occ_out: the occupancy of out.
    """
    nz, ny, nx = rho.shape
    zero = F32(0.0)
    one = F32(1.0)
    for kq in prange(nz):
        k = np.int64(kq)
        fxr = np.empty(nx + 1, np.float32)
        lo = np.empty(nx, np.float32)
        hi = np.empty(nx, np.float32)
        lost = 0.0
        flushed = 0.0
        floor = F32(DENSITY_FLOOR)
        if k == nz - 1:
            for j in range(ny):
                for i in range(nx):
                    lost += fz[nz, j, i]
        if k == 0:
            for j in range(ny):
                for i in range(nx):
                    deposited_per_column[j, i] -= fz[0, j, i]
        # y faces of row j = 0 (the boundary)
        for i in range(nx):
            c = s * v[k, 0, i]
            lo[i] = min(c, zero) * rho[k, 0, i] if open_y else zero
            lost -= lo[i]
        for j in range(ny):
            active = (occ[k, j] != 0 or (j > 0 and occ[k, j - 1] != 0) or (j < ny - 1 and occ[k, j + 1] != 0)
                      or (k > 0 and occ[k - 1, j] != 0) or (k < nz - 1 and occ[k + 1, j] != 0))
            if not active:
                # rows j-1, j, j+1 of this slab are empty: face j+1 carries nothing either
                for i in range(nx):
                    out[k, j, i] = zero
                    lo[i] = zero
                occ_out[k, j] = 0
                continue
            # x faces of the row; boundary faces 0 and nx
            c = s * u[k, j, 0]
            fxr[0] = min(c, zero) * rho[k, j, 0] if open_x else zero
            c = s * u[k, j, nx]
            fxr[nx] = max(c, zero) * rho[k, j, nx - 1] if open_x else zero
            lost += fxr[nx] - fxr[0]
            for i in (1, nx - 1):
                if i >= 1 and i <= nx - 1:
                    rl = rho[k, j, i - 1]
                    rr = rho[k, j, i]
                    fxr[i] = _face_flux(s * u[k, j, i], rho[k, j, max(i - 2, 0)], rl, rr,
                                        rho[k, j, min(i + 1, nx - 1)], one if i >= 2 else zero,
                                        one if i + 1 <= nx - 1 else zero,
                                        _cap(rl, s * speed[k, j, i - 1]), _cap(rr, s * speed[k, j, i]))
            for i in range(2, nx - 1):
                rl = rho[k, j, i - 1]
                rr = rho[k, j, i]
                fxr[i] = _face_flux(s * u[k, j, i], rho[k, j, i - 2], rl, rr, rho[k, j, i + 1], one, one,
                                    _cap(rl, s * speed[k, j, i - 1]), _cap(rr, s * speed[k, j, i]))
            # y faces j + 1
            if j == ny - 1:
                for i in range(nx):
                    c = s * v[k, ny, i]
                    hi[i] = max(c, zero) * rho[k, ny - 1, i] if open_y else zero
                    lost += hi[i]
            else:
                jll = max(j - 1, 0)
                jrr = min(j + 2, ny - 1)
                h_ll = one if j >= 1 else zero
                h_rr = one if j + 2 <= ny - 1 else zero
                for i in range(nx):
                    rl = rho[k, j, i]
                    rr = rho[k, j + 1, i]
                    hi[i] = _face_flux(s * v[k, j + 1, i], rho[k, jll, i], rl, rr, rho[k, jrr, i], h_ll, h_rr,
                                       _cap(rl, s * speed[k, j, i]), _cap(rr, s * speed[k, j + 1, i]))
            any_ = False
            fl = zero
            for i in range(nx):
                val = rho[k, j, i] + ((fxr[i] - fxr[i + 1]) + (lo[i] - hi[i]) + (fz[k, j, i] - fz[k + 1, j, i]))
                small = val < floor
                fl += val if small else zero
                val = zero if small else val
                out[k, j, i] = val
                any_ |= val != zero
            flushed += fl
            occ_out[k, j] = 1 if any_ else 0
            lo, hi = hi, lo
        slab_out[k] = lost
        slab_flushed[k] = flushed


# ----------------------------------------------------------------------------- z tridiagonal solve
# After the x and y transforms the MAC Poisson equation decouples into one tridiagonal system
# along z per (ky, kx) mode; solving it directly (Thomas) replaces the forward and the inverse
# z-transforms: two streaming passes over contiguous (y, x) rows instead of two strided FFTs.

def tridiag_factors(lam_xy_h2, nz, top_dirichlet):
    """Thomas factors of the z systems, in float64: piv, (nz, ny, nx).

    System per mode (times h^2): phi[k-1] + (lam_xy_h2 - 2) phi[k] + phi[k+1] = h^2 rhs[k],
    floor k = 0 free-slip (ghost phi[-1] = phi[0]: diagonal lam - 1); top k = nz-1 closed
    (ghost = phi: lam - 1) or open (phi = 0 on the face, ghost = -phi: lam - 3).
    piv[k] = 1 / (b[k] - cp[k-1]) and cp[k] = piv[k] (super-diagonal 1), so one array serves.
    A singular mode (lam 0 with a closed top: the constant) gets piv = 0; the caller fills it."""
    lam = np.asarray(lam_xy_h2, dtype=np.float64)
    ny, nx = lam.shape
    piv = np.zeros((nz, ny, nx))
    singular = (lam == 0.0) & (not top_dirichlet)
    lam_s = np.where(singular, -1.0, lam)   # any regular value; overwritten below
    prev = np.zeros((ny, nx))
    for k in range(nz):
        b = lam_s - 2.0
        if k == 0:
            b = b + 1.0
        if k == nz - 1:
            b = b + (-1.0 if top_dirichlet else 1.0)
        p_ = 1.0 / (b - prev)
        piv[k] = p_
        prev = p_
    piv[:, singular] = 0.0
    return piv


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def tridiag_solve_z(rhs, h2, piv, out, scratch):
    """out = solution of the z systems of ``tridiag_factors`` for right-hand side rhs (1/s),
    times h2 = h^2 (m^2); scratch: (nz, ny, nx) float64.  Parallel over y rows; in each, the
    forward and back substitution run over z with contiguous x rows inside."""
    nz, ny, nx = rhs.shape
    for j in prange(ny):
        for i in range(nx):
            scratch[0, j, i] = h2 * rhs[0, j, i] * piv[0, j, i]
        for k in range(1, nz):
            for i in range(nx):
                scratch[k, j, i] = (h2 * rhs[k, j, i] - scratch[k - 1, j, i]) * piv[k, j, i]
        for i in range(nx):
            out[nz - 1, j, i] = scratch[nz - 1, j, i]
        for k in range(nz - 2, -1, -1):
            for i in range(nx):
                x = scratch[k, j, i] - piv[k, j, i] * scratch[k + 1, j, i]   # super-diagonal 1: cp = piv
                scratch[k, j, i] = x
                out[k, j, i] = x


BLAS_BLOCK_MNK = 131072   # 1, largest m*n*k of one BLAS product here: OpenBLAS runs products up to
# 262144 on one thread; above it spawns its own threads inside numba's (measured at 128^3:
# a 30x slower step), so products are split into row blocks below the limit


@njit(cache=True, fastmath=True, error_model="numpy")
def _dot_blocked(a, right, tmp, left, out):
    """tmp = a @ right, then out = left @ tmp, each as products of <= BLAS_BLOCK_MNK by rows."""
    n_r, n_c = a.shape
    rb = max(1, BLAS_BLOCK_MNK // max(n_c * right.shape[1], 1))
    for r0 in range(0, n_r, rb):
        r1 = min(n_r, r0 + rb)
        np.dot(a[r0:r1], right, tmp[r0:r1])
    rb = max(1, BLAS_BLOCK_MNK // max(left.shape[1] * tmp.shape[1], 1))
    for r0 in range(0, left.shape[0], rb):
        r1 = min(left.shape[0], r0 + rb)
        np.dot(left[r0:r1], tmp, out[r0:r1])


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def transform_xy(a, out, left, right, s1, s2):
    """out[k] = left @ a[k] @ right for every z-slab k: the x and y trigonometric transforms of
    the pressure solve as two small matrix products per slab (BLAS, one slab per thread).
    Forward: left = M_y, right = M_x^T; inverse: left = M_y^T, right = M_x (orthonormal).
    The products run in float64 (s1, s2: (nz, ny, nx) float64 scratch): a float32 product's
    rounding tripled the projection residual against pocketfft's float32 transforms."""
    nz, ny, nx = a.shape
    for k in prange(nz):
        t1 = s1[k]
        t2 = s2[k]
        for j in range(ny):
            for i in range(nx):
                t1[j, i] = a[k, j, i]
        _dot_blocked(t1, right, t2, left, t1)
        for j in range(ny):
            for i in range(nx):
                out[k, j, i] = t1[j, i]


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def divergence_transform_xy(u, v, w, inv_h, out, left, right, s1, s2):
    """``divergence`` of the MAC velocity (1/s) followed by ``transform_xy`` (forward), per
    slab in one parallel loop (one launch, no divergence array in between).  Runs in the
    precision of left, right, s1, s2 (the caller uses float32 here: the forward transform's
    rounding does not show in the residual, the inverse's does)."""
    nz, ny, nx = out.shape
    for k in prange(nz):
        t1 = s1[k]
        t2 = s2[k]
        for j in range(ny):
            for i in range(nx):
                t1[j, i] = (u[k, j, i + 1] - u[k, j, i] + v[k, j + 1, i] - v[k, j, i]
                            + w[k + 1, j, i] - w[k, j, i]) * inv_h
        _dot_blocked(t1, right, t2, left, t1)
        for j in range(ny):
            for i in range(nx):
                out[k, j, i] = t1[j, i]


@njit(cache=True, parallel=True, fastmath=True, error_model="numpy")
def advect_detail(uc, vc, wc, s, rk2, d0, d1, d2, d3, d4, d5, o0, o1, o2, o3, o4, o5):
    """Semi-Lagrangian advection of the 6 detail coordinate fields d0..d5 into o0..o5:
    ``departure_points`` (RK2 midpoint if rk2, else one Euler step from the cell's own
    velocity, Crane et al.'s backtrace) and ``sample_at`` (clamped) in one parallel loop, the
    departure point and its trilinear weights computed once per cell for all six (one launch)."""
    nz, ny, nx = uc.shape
    hs = F32(0.5) * s
    for k in prange(nz):
        fk = F32(k)
        for j in range(ny):
            fj = F32(j)
            for i in range(nx):
                fi = F32(i)
                if rk2:
                    i0, j0, k0, fx, fy, fz = _cell_weights(fi - hs * uc[k, j, i], fj - hs * vc[k, j, i],
                                                           fk - hs * wc[k, j, i], nx, ny, nz)
                    x = fi - s * _lerp3(uc, i0, j0, k0, fx, fy, fz)
                    y = fj - s * _lerp3(vc, i0, j0, k0, fx, fy, fz)
                    z = fk - s * _lerp3(wc, i0, j0, k0, fx, fy, fz)
                else:
                    x = fi - s * uc[k, j, i]
                    y = fj - s * vc[k, j, i]
                    z = fk - s * wc[k, j, i]
                a0, b0, c0, gx, gy, gz = _cell_weights(x, y, z, nx, ny, nz)
                o0[k, j, i] = _lerp3(d0, a0, b0, c0, gx, gy, gz)
                o1[k, j, i] = _lerp3(d1, a0, b0, c0, gx, gy, gz)
                o2[k, j, i] = _lerp3(d2, a0, b0, c0, gx, gy, gz)
                o3[k, j, i] = _lerp3(d3, a0, b0, c0, gx, gy, gz)
                o4[k, j, i] = _lerp3(d4, a0, b0, c0, gx, gy, gz)
                o5[k, j, i] = _lerp3(d5, a0, b0, c0, gx, gy, gz)
