"""Dust as a grid fluid (Sect. 3.3, 4.3) after Stam 1999 / Crane et al. 2007 (GPU Gems 3, ch. 30).

Choices where the paper is open (it only cites [14] and adds animated noise [21]):

* Grid: staggered MAC grid (velocity components on cell faces, density at cell
  centres).  Divergence and pressure gradient are then compact, the discrete
  projection is exact with no checkerboard null space (a collocated grid needs
  the wide stencil), and "divergence after projection" is a meaningful number.
* Step order (Stam): forces (dust buoyancy, vorticity confinement, both from
  the state at the start of the step) -> velocity self-advection -> projection
  -> density advection with the projected velocity (flux form: settling inside
  the fluxes) -> settling (semi-Lagrangian density only) -> dissipation ->
  detail field.
* Advection: velocity and detail coordinates semi-Lagrangian (Crane et al.):
  velocity one Euler backtrace from each face, trilinear; cell fields an RK2
  (midpoint) backtrace; ``advection='maccormack'`` uses MacCormack with min/max
  clamping for the semi-Lagrangian cell fields.
* Density (``density_advection``): 'flux' (default) is a conservative
  finite-volume scheme on the MAC faces: per face the donor cell's value plus
  its minmod-limited slope times (1 - |c|)/2 (second-order upwind, van Leer),
  each face flux computed once and applied to both cells, so mass changes only
  through the domain faces, by construction (closed box, 200 steps, 24^3, 30
  sources: -3e-8 relative, float32 rounding).  Substeps: every cell's outgoing
  Courant sum <= 0.99 (``kernels.FLUX_CFL``, the donor-cell limit), and every
  face value is capped at 0.999 rho / (the donor's outgoing Courant sum), so no
  cell gives more than 0.999 of its dust per substep: the density stays >= 0 by
  construction (the cap only binds at steep fronts with Courant sums > 2/3).  A
  uniform density stays uniform to dt * max|div| (the projection residual).
  The settling velocity is added to the z-face fluxes (what crosses the floor
  is deposited), open faces let dust out (counted exactly in
  ``mass_outflow``) and bring clean air in.  Densities below 1e-30 kg/m^3
  (``kernels.DENSITY_FLOOR``) are set to 0 and counted in ``mass_flushed``: the
  upwind tails of a front otherwise decay into float32 subnormals, which made
  the substeps 3x slower.  Cost grows with the Courant
  number (substeps in bench.bench_debris_dust: 1 at 32^3, 3 at 64^3, 8 at 128^3).
  'semi_lagrangian' advects the density like the detail fields (trilinear, or
  MacCormack).  That is not conservative: trilinear interpolation error
  ~ h^2 f(1-f) q''/8 does not integrate to zero when the fractional offset f
  varies over a blob (shear, jets), so under-resolved dust loses or gains mass:
  measured without correction, 24^3 closed box, 30 one-cell sources at 2 m/s,
  200 steps of 1/60 s: -50 % (no buoyancy), -19 %..-34 % (buoyancy -8);
  a smooth blob (sigma = 2 cells) in a box vortex: -11 % per revolution; a
  uniform translation: exact.  With ``conserve_mass`` (default) that path resets
  the total dust mass after advection to the mass before it minus the upwind
  outflow through open faces (closed box: exactly the mass before), and settles
  in a separate upwind pass.  Sources, settling onto the floor, dissipation and
  outflow are accounted for separately (``mass_added``, ``mass_deposited``,
  ``mass_dissipated``, ``mass_outflow``).
* Pressure: direct Poisson solver.  The MAC Laplacian on a box is diagonalised
  by fast trigonometric transforms per axis: DCT-II for closed (Neumann)
  walls, DST-II for open faces (phi = 0 on the face), DCT-IV for the open-top /
  free-slip-floor z axis.  ``pressure_solver='fft_tridiagonal'`` (default)
  transforms x and y only and solves the tridiagonal system along z per mode
  (Thomas, float64); 'fft3' transforms all three axes (pocketfft).  The x and
  y transforms are (n, n) matrix products per z-slab when both axes have <=
  ``dense_transform_max`` (64) cells (BLAS in row blocks, on numba's threads;
  forward float32, inverse float64), else pocketfft.  All solve the
  projection to float32 rounding, no iteration count to tune.  Residual =
  max|div| * dt after the projection (dimensionless, the fraction of a cell
  volume created per step), at 64^3 in bench.bench_debris_dust (200 jets,
  median of 30 steps): 3.2e-7 default (max|div| h / max|u| 1.4e-7), 7.7e-7
  fft3, 8.1e-7 tridiagonal with pocketfft x/y; random velocity fields at
  24^3: max|div| after / before 2.4e-7..4.4e-7.  ``max_divergence`` (1/s) and
  ``residual`` are measured after every step.  The dust grid has no internal
  obstacles (the paper's dust does not collide with the debris or the walls),
  which is what makes the direct solver exact.
* Boundaries: ``boundary='closed'``: all six walls free-slip (zero normal
  velocity).  ``'open'``: the floor (z = grid bottom) stays free-slip, the
  other five faces are open (phi = 0, clean air flows in, dust flows out).
* Dust: a density field (kg/m^3) with buoyancy f_z = buoyancy * rho (default
  -g / rho_air: dusty air is heavier and sinks; a positive value makes it rise),
  its magnitude capped at ``max_buoyancy_acceleration`` (default g: the linear
  law holds for dust much thinner than air; dust far denser falls at most in
  free fall, and the cap keeps a near-solid cell from driving the flow at
  absurd speeds)
  and a settling velocity w_s (m/s, default the Stokes speed of a 1 um granite
  grain) applied as a conservative upwind flux; what settles out of the bottom
  cells lands on the floor (``deposited`` per column, ``mass_deposited``).
* Sources (the paper): the dust mass goes into the density of the cell nearest
  the element centre (kg / cell volume) and that cell's face velocities are set
  to the element's; ``splat=True`` spreads over the 8 nearest cells instead.
* Detail (ref. [21], advected textures): two sets of texture coordinates (in
  cells) advected with the flow, each reset to the rest position every
  ``detail_period`` seconds, half a period apart (backtrace Euler as Crane et al.,
  or RK2 with ``detail_backtrace='rk2'``: 64^3 step 1.1-1.7 ms longer; the density and
  velocity advection do not depend on it); ``detail_weights`` gives the
  triangle-blend weights of the two layers (sum 1).  A renderer samples noise
  at both coordinate sets and blends.
"""
from __future__ import annotations

import time as _t
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft

from ..validate import array
from . import kernels as K
from .grid import Grid

ENCODING_FLOAT32 = 0
ENCODING_UINT8 = 1
ENCODING_FLOAT16 = 2
_ENC_NAMES = {"float32": ENCODING_FLOAT32, "uint8": ENCODING_UINT8, "float16": ENCODING_FLOAT16}
MAX_DENSITY = 1.0e30   # kg/m^3, most a source may put in one cell: float32 grid, headroom for advection sums
MAX_SOURCE_SPEED = 1.0e4   # m/s, fastest dust source velocity accepted (fragments fly at tens of m/s)
MAX_FLUX_SUBSTEPS = 4096   # most flux-advection substeps one step may take (a Courant number of ~4000)


@dataclass
class DustParams:
    """Dust fluid parameters (SI units)."""

    boundary: str = "open"                 # 'open' or 'closed'
    advection: str = "semi_lagrangian"     # or 'maccormack'
    vorticity: float = 2.0                 # 1, confinement strength epsilon
    buoyancy: float = -9.81 / 1.2          # m^4 kg^-1 s^-2: w acceleration per kg/m^3 of dust
    max_buoyancy_acceleration: float = 9.81  # m/s^2, cap on |buoyancy * rho| (free fall)
    settling_velocity: float = 3.15e-4     # m/s, downward (Stokes, 1 um granite grain)
    density_dissipation: float = 0.0       # 1/s
    velocity_dissipation: float = 0.0      # 1/s
    conserve_mass: bool = True             # semi-Lagrangian density only: rescale to the mass before
    detail: bool = True
    detail_period: float = 1.0             # s
    detail_backtrace: str = "euler"        # the detail layers' backtrace: 'euler' (Crane et al. 2007's
    # semi-Lagrangian step; the 64^3 step 8.97 ms against 10.65 with 'rk2' here) or 'rk2' (second order)
    workers: int = 1                       # FFT threads (pocketfft; 2 ran slower than 1 on 2 cores)
    density_advection: str = "flux"        # 'flux' (conservative, default) or 'semi_lagrangian'
    pressure_solver: str = "fft_tridiagonal"  # or 'fft3': transforms on all three axes
    dense_transform_max: int = 64          # cells: x, y transforms as matrix products up to this size

    def __post_init__(self):
        if self.boundary not in ("open", "closed"):
            raise ValueError("boundary must be 'open' or 'closed'")
        if self.advection not in ("semi_lagrangian", "maccormack"):
            raise ValueError("advection must be 'semi_lagrangian' or 'maccormack'")
        if self.density_advection not in ("flux", "semi_lagrangian"):
            raise ValueError("density_advection must be 'flux' or 'semi_lagrangian'")
        if self.pressure_solver not in ("fft_tridiagonal", "fft3"):
            raise ValueError("pressure_solver must be 'fft_tridiagonal' or 'fft3'")
        if self.settling_velocity < 0:
            raise ValueError("settling_velocity is a downward speed, >= 0")
        if self.detail_backtrace not in ("rk2", "euler"):
            raise ValueError("detail_backtrace must be 'rk2' or 'euler'")
        if self.detail_period <= 0:
            raise ValueError("detail_period must be > 0")
        if not self.max_buoyancy_acceleration > 0:
            raise ValueError("max_buoyancy_acceleration must be > 0 (m/s^2)")


def _eigs(n, kind):
    k = np.arange(n, dtype=np.float64)
    if kind == "neumann":
        th = np.pi * k / n
    elif kind == "dirichlet":
        th = np.pi * (k + 1) / n
    else:  # neumann low, dirichlet high
        th = np.pi * (k + 0.5) / n
    return 2.0 * np.cos(th) - 2.0


def _fwd(a, axis, kind, workers):
    if kind == "neumann":
        return sfft.dct(a, type=2, axis=axis, norm="ortho", workers=workers, overwrite_x=True)
    if kind == "dirichlet":
        return sfft.dst(a, type=2, axis=axis, norm="ortho", workers=workers, overwrite_x=True)
    return sfft.dct(a, type=4, axis=axis, norm="ortho", workers=workers, overwrite_x=True)


def _inv(a, axis, kind, workers):
    if kind == "neumann":
        return sfft.idct(a, type=2, axis=axis, norm="ortho", workers=workers, overwrite_x=True)
    if kind == "dirichlet":
        return sfft.idst(a, type=2, axis=axis, norm="ortho", workers=workers, overwrite_x=True)
    return sfft.idct(a, type=4, axis=axis, norm="ortho", workers=workers, overwrite_x=True)


class DustSim:
    """Dust grid fluid; see the module docstring.  ``density`` is (nx, ny, nz) kg/m^3."""

    def __init__(self, grid: Grid, params: DustParams | None = None):
        self.grid = grid
        self.params = params or DustParams()
        nx, ny, nz = grid.dims
        f32 = np.float32
        self._rho = np.zeros((nz, ny, nx), f32)
        self.u = np.zeros((nz, ny, nx + 1), f32)
        self.v = np.zeros((nz, ny + 1, nx), f32)
        self.w = np.zeros((nz + 1, ny, nx), f32)
        self._u2, self._v2, self._w2 = np.zeros_like(self.u), np.zeros_like(self.v), np.zeros_like(self.w)
        self._div = np.zeros((nz, ny, nx), f32)
        self._scratch = [np.zeros((nz, ny, nx), f32) for _ in range(7)]
        self._mc_scratch = [np.zeros((nz, ny, nx), f32) for _ in range(3)] if self.params.advection == "maccormack" else None
        self.deposited = np.zeros((ny, nx), np.float64)   # kg/m^3-cells landed per floor column
        opn = self.params.boundary == "open"
        self._open = opn
        self._kinds = ("neumann_dirichlet" if opn else "neumann",          # z (axis 0)
                       "dirichlet" if opn else "neumann",                  # y (axis 1)
                       "dirichlet" if opn else "neumann")                  # x (axis 2)
        h = grid.cell_size
        lam = (_eigs(nz, self._kinds[0])[:, None, None] + _eigs(ny, self._kinds[1])[None, :, None]
               + _eigs(nx, self._kinds[2])[None, None, :]) / (h * h)
        with np.errstate(divide="ignore"):
            inv = np.where(lam != 0.0, 1.0 / lam, 0.0)  # all-Neumann: drop the constant mode
        self._inv_lam = inv.astype(f32)
        # z direct (Thomas) after the x, y transforms: factors per (ky, kx) mode
        lam_xy_h2 = _eigs(ny, self._kinds[1])[:, None] + _eigs(nx, self._kinds[2])[None, :]
        self._tri_piv = K.tridiag_factors(lam_xy_h2, nz, top_dirichlet=opn)
        self._tri_singular = (not opn)            # the (0, 0) mode of the closed box: the constant
        self._dense_xy = None
        if max(nx, ny) <= self.params.dense_transform_max:
            mx = np.ascontiguousarray(_fwd(np.eye(nx), 0, self._kinds[2], 1))   # M @ a == _fwd(a), float64
            my = np.ascontiguousarray(_fwd(np.eye(ny), 0, self._kinds[1], 1))
            # forward in float32 (no effect on the residual: 3.2e-7 against 2.9e-7 in float64 at 64^3),
            # inverse in float64 (float32 there: 2.2e-6)
            self._dense_xy = ((my.astype(f32), np.ascontiguousarray(mx.T, dtype=f32)),
                              (np.ascontiguousarray(my.T), mx))
            self._xy_scratch = np.zeros((nz, ny, nx), np.float64)   # with _tri_scratch: transform_xy's
            self._xy_scratch32 = (np.zeros((nz, ny, nx), f32), np.zeros((nz, ny, nx), f32))
        self._tri_scratch = np.zeros((nz, ny, nx), np.float64)
        ez = _eigs(nz, self._kinds[0])
        with np.errstate(divide="ignore"):
            self._inv_ez = np.where(ez != 0.0, 1.0 / ez, 0.0) * h * h   # 1-D solve of that mode
        self._pbuf = (np.zeros((nz, ny, nx), f32), np.zeros((nz, ny, nx), f32))
        self._slab = np.zeros(nz + 1, np.float64)            # per-slab reductions
        self._slab2 = np.zeros(nz + 1, np.float64)
        self._out_speed = 0.0
        self._speed = np.zeros((nz, ny, nx), f32)   # per cell: sum of outgoing face speeds, m/s
        self._rho_tmp = np.zeros((nz, ny, nx), f32)           # flux substep double buffer
        self._fz = np.zeros((nz + 1, ny, nx), f32)            # z-face fluxes of a flux substep
        self._occ = (np.zeros((nz, ny), np.uint8), np.zeros((nz, ny), np.uint8))   # rows with dust
        self._mc_fwd = np.zeros((nz, ny, nx), f32) if self.params.advection == "maccormack" else None
        self.flux_substeps = 0       # substeps of the last flux-form density advection
        self.courant = 0.0           # largest outgoing Courant sum of a cell in the last step (cells)
        n_fields = 7 if self.params.detail else 1
        self._fields = np.zeros((n_fields, nz, ny, nx), f32)  # [rho, detail a xyz, detail b xyz]
        self._fields_out = np.zeros_like(self._fields)
        self._zero_outside = np.zeros(n_fields, dtype=np.bool_)
        self._zero_outside[0] = opn
        self._rest = None
        if self.params.detail:
            kk, jj, ii = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
            self._rest = np.stack([ii, jj, kk]).astype(f32) + 0.5
            self._fields[1:4] = self._rest
            self._fields[4:7] = self._rest
        self._detail_phase = np.array([0.0, 0.5]) * self.params.detail_period
        self.time = 0.0
        self.steps = 0
        self.max_divergence = 0.0
        self.residual = 0.0
        self.mass_added = 0.0
        self.mass_deposited = 0.0
        self.mass_outflow = 0.0
        self.mass_dissipated = 0.0
        self.mass_flushed = 0.0      # kg set to 0 below kernels.DENSITY_FLOOR by the flux path
        self.mass_correction = 0.0   # total |relative| correction applied by conserve_mass
        self.timings = {}

    # ---------------------------------------------------------------- fields
    @property
    def density(self) -> np.ndarray:
        """(nx, ny, nz) view, kg/m^3; its memory is x fastest (flat index i + nx (j + ny k))."""
        return self._fields[0].T

    @property
    def density_zyx(self) -> np.ndarray:
        """The C-ordered (nz, ny, nx) array behind ``density``."""
        return self._fields[0]

    def total_mass(self) -> float:
        """Dust mass in the grid, kg (float64 sum of density * cell volume)."""
        return float(np.sum(self._fields[0], dtype=np.float64)) * self.grid.cell_volume

    def deposited_mass(self) -> float:
        return float(self.deposited.sum()) * self.grid.cell_volume

    @property
    def detail_coords(self):
        """(2, 3, nz, ny, nx) float32 texture coordinates in cells (u v w) of the two layers, or None."""
        if not self.params.detail:
            return None
        return self._fields[1:7].reshape(2, 3, *self._fields.shape[1:])

    @property
    def detail_weights(self) -> np.ndarray:
        """(2,) blend weights of the two detail layers (triangle in each layer's phase)."""
        t = self._detail_phase / self.params.detail_period
        wgt = 1.0 - np.abs(2.0 * t - 1.0)
        s = wgt.sum()
        return wgt / s if s > 0 else np.array([0.5, 0.5])

    # ---------------------------------------------------------------- sources
    def add_sources(self, positions, velocities, masses, splat: bool = False):
        """Inject dust: masses (K,) kg at positions (K,3) m with velocities (K,3) m/s.

        Points outside the grid go to the nearest cell (clamped)."""
        m = array("dust source masses", np.asarray(masses, dtype=float).reshape(-1), (-1,), lo=0.0)
        k = len(m)
        pos = array("dust source positions", positions, (k, 3)) if k else np.zeros((0, 3))
        vel = array("dust source velocities", velocities, (k, 3)) if k else np.zeros((0, 3))
        if k == 0:
            return
        fast = np.abs(vel).max(axis=1) > MAX_SOURCE_SPEED
        if fast.any():
            i = int(np.argmax(fast))
            raise ValueError(f"dust source velocities: entry {i} = {vel[i].tolist()} m/s exceeds {MAX_SOURCE_SPEED:g} m/s")
        big = m / self.grid.cell_volume > MAX_DENSITY
        if big.any():
            i = int(np.argmax(big))
            raise ValueError(f"dust source masses: entry {i} = {m[i]!r} kg would put more than {MAX_DENSITY:g} "
                             f"kg/m^3 in one cell (the density grid is float32)")
        g = self.grid
        cell_pos = (pos - g.origin) / g.cell_size
        hi = np.asarray(g.dims, dtype=np.float64) - 1e-6
        cell_pos = np.clip(cell_pos, 0.0, hi)
        amount = m / g.cell_volume
        K.splat_sources(self._fields[0], self.u, self.v, self.w, np.ascontiguousarray(cell_pos),
                        vel, amount, bool(splat))
        self._enforce_walls()
        self.mass_added += float(m.sum())

    # ---------------------------------------------------------------- step
    def _enforce_walls(self):
        self.w[0] = 0.0  # free-slip floor
        if not self._open:
            self.u[:, :, 0] = 0.0
            self.u[:, :, -1] = 0.0
            self.v[:, 0, :] = 0.0
            self.v[:, -1, :] = 0.0
            self.w[-1] = 0.0

    def project(self):
        """Make the velocity discretely divergence-free: direct solve of L phi = div, then
        u -= grad phi.  'fft_tridiagonal' (default): trigonometric transforms along x and y
        (module docstring), a tridiagonal (Thomas, float64) solve per mode along z, inverse
        transforms; 'fft3': transforms along all three axes.  Both are exact up to float32
        rounding.  Sets ``max_divergence`` (1/s), measured after the projection."""
        h = self.grid.cell_size
        a, b = self._pbuf
        wk = self.params.workers
        dense = self.params.pressure_solver != "fft3" and self._dense_xy is not None
        if dense:   # divergence and the forward x, y transforms in one pass, into b
            K.divergence_transform_xy(self.u, self.v, self.w, np.float32(1.0 / h), b, *self._dense_xy[0],
                                      *self._xy_scratch32)
            a, b = b, a
        else:
            K.divergence(self.u, self.v, self.w, np.float32(1.0 / h), a)
        if self.params.pressure_solver == "fft3":
            for ax in (2, 1, 0):
                a = _fwd(a, ax, self._kinds[ax], wk)
            a *= self._inv_lam
            for ax in (0, 1, 2):
                a = _inv(a, ax, self._kinds[ax], wk)
            phi = np.ascontiguousarray(a, dtype=np.float32)
        else:
            if not dense:
                for ax in (2, 1):
                    a = _fwd(a, ax, self._kinds[ax], wk)
                # pocketfft may return a's own memory under a new array object
                b = self._pbuf[0] if np.shares_memory(a, self._pbuf[1]) else self._pbuf[1]
            K.tridiag_solve_z(a, np.float32(h * h), self._tri_piv, b, self._tri_scratch)
            if self._tri_singular:
                col = _fwd(a[:, 0, 0].astype(np.float64), 0, self._kinds[0], 1) * self._inv_ez
                b[:, 0, 0] = _inv(col, 0, self._kinds[0], 1)
            if dense:
                K.transform_xy(b, a, *self._dense_xy[1], self._tri_scratch, self._xy_scratch)
                phi = a
            else:
                for ax in (1, 2):
                    b = _inv(b, ax, self._kinds[ax], wk)
                phi = np.ascontiguousarray(b, np.float32)
        K.subtract_gradient(self.u, self.v, self.w, phi, np.float32(1.0 / h), self._open, self._open, self._open)
        uc, vc, wc = self._scratch[:3]
        md, so = K.after_projection(self.u, self.v, self.w, self._fields[0], np.float32(1.0 / h),
                                    np.float32(self.params.settling_velocity), self._div, self._speed,
                                    uc, vc, wc, self._occ[0], self._slab, self._slab2)
        self.max_divergence = float(md)
        self._out_speed = float(so)   # m/s, largest outgoing face-speed sum of a cell (flux substeps)
        # (also left by the same pass: the cell-centred velocity in _scratch[:3], the density's
        # row occupancy in _occ[0]; step() uses them)
        return phi

    def step(self, dt: float):
        p = self.params
        g = self.grid
        h = g.cell_size
        s = np.float32(dt / h)
        t0 = _t.perf_counter()
        rho = self._fields[0]
        # forces, both evaluated on the velocity at the start of the step
        lim = np.float32(p.max_buoyancy_acceleration * dt)   # m/s, buoyancy's largest velocity change
        if p.vorticity != 0.0:
            fx, fy, fz, wx, wy, wz, wm = self._scratch
            K.vorticity_force(self.u, self.v, self.w, np.float32(p.vorticity * h * dt), np.float32(1.0 / h),
                              fx, fy, fz, wx, wy, wz, wm)
            K.add_cell_force_to_faces(self.u, self.v, self.w, fx, fy, fz, rho, np.float32(p.buoyancy * dt), lim)
        elif p.buoyancy != 0.0:
            K.add_buoyancy(self.w, rho, np.float32(p.buoyancy * dt), lim)
        self._enforce_walls()
        t1 = _t.perf_counter()
        # velocity self-advection
        K.advect_velocity_fused(self.u, self.v, self.w, self._u2, self._v2, self._w2, s)
        self.u, self._u2 = self._u2, self.u
        self.v, self._v2 = self._v2, self.v
        self.w, self._w2 = self._w2, self.w
        if p.velocity_dissipation > 0:
            f = np.float32(1.0 / (1.0 + p.velocity_dissipation * dt))
            self.u *= f
            self.v *= f
            self.w *= f
        self._enforce_walls()
        t2 = _t.perf_counter()
        self.project()
        self.residual = self.max_divergence * dt
        t3 = _t.perf_counter()
        flux = p.density_advection == "flux"
        if flux:
            self._advect_density_flux(dt, s)
        t4 = _t.perf_counter()
        # cell fields by semi-Lagrangian advection: the detail layers, and the density unless flux
        first = 1 if flux else 0
        m_before = out_flow = 0.0
        if not flux:
            m_before = float(np.sum(rho, dtype=np.float64))
            if self._open:
                out_flow = K.outflow_mass(self.u, self.v, self.w, rho, float(s), True, True, True)
        if first < len(self._fields) and first == 1 and p.advection == "semi_lagrangian":
            uc, vc, wc = self._scratch[:3]   # the projected velocity's, from project()
            fi, fo = self._fields, self._fields_out
            K.advect_detail(uc, vc, wc, s, p.detail_backtrace == "rk2", fi[1], fi[2], fi[3], fi[4], fi[5], fi[6],
                            fo[1], fo[2], fo[3], fo[4], fo[5], fo[6])
        elif first < len(self._fields):
            uc, vc, wc, px, py, pz = self._scratch[:6]   # uc, vc, wc from project()
            K.departure_points(uc, vc, wc, s, np.float32(0.0), px, py, pz)
            for f in range(first, len(self._fields)):
                K.sample_at(self._fields[f], px, py, pz, self._fields_out[f], bool(self._zero_outside[f]))
            if p.advection == "maccormack":
                bx, by, bz = self._mc_scratch
                K.departure_points(uc, vc, wc, -s, np.float32(0.0), bx, by, bz)
                back = self._scratch[6]
                fwd = self._mc_fwd
                for f in range(first, len(self._fields)):
                    K.sample_at(self._fields_out[f], bx, by, bz, back, bool(self._zero_outside[f]))
                    fwd[...] = self._fields_out[f]
                    K.maccormack_correct(self._fields[f], fwd, back, px, py, pz, self._fields_out[f])
        self._fields, self._fields_out = self._fields_out, self._fields   # every field was written
        rho = self._fields[0]
        if not flux:
            out_flow = min(out_flow, m_before)
            self.mass_outflow += out_flow * g.cell_volume
            if p.conserve_mass:
                m_after = float(np.sum(rho, dtype=np.float64))
                target = m_before - out_flow
                if m_after > 0 and target > 0:
                    f = target / m_after
                    rho *= np.float32(f)
                    self.mass_correction += abs(f - 1.0)
        t5 = _t.perf_counter()
        # settling (semi-Lagrangian path; the flux path settles inside its fluxes)
        if p.settling_velocity > 0 and not flux:
            c_tot = p.settling_velocity * dt / h
            n_sub = int(np.ceil(c_tot))
            before = self.deposited.sum()
            for _ in range(n_sub):
                K.settle(rho, c_tot / n_sub, self.deposited)
            self.mass_deposited += float(self.deposited.sum() - before) * g.cell_volume
        if p.density_dissipation > 0:
            m0 = self.total_mass()
            rho *= np.float32(1.0 / (1.0 + p.density_dissipation * dt))
            self.mass_dissipated += m0 - self.total_mass()
        # detail layers: reset each layer at the end of its period
        if p.detail:
            self._detail_phase += dt
            for layer in range(2):
                if self._detail_phase[layer] >= p.detail_period:
                    self._detail_phase[layer] %= p.detail_period
                    self._fields[1 + 3 * layer:4 + 3 * layer] = self._rest
        t6 = _t.perf_counter()
        self.timings = {"forces": t1 - t0, "advect_velocity": t2 - t1, "project": t3 - t2,
                        "advect_scalars": (t4 - t3) + (t5 - t4), "advect_density_flux": t4 - t3,
                        "advect_semi_lagrangian": t5 - t4, "settle_detail": t6 - t5, "total": t6 - t0}
        self.time += dt
        self.steps += 1

    def _advect_density_flux(self, dt, s):
        """Conservative density advection (``kernels.flux_z_faces`` + ``flux_update``) with the projected face
        velocities and the settling speed, substepped so that every cell's outgoing Courant sum
        is <= ``kernels.FLUX_CFL`` (density stays >= 0); the result goes to ``_fields_out[0]``
        (swapped in with the semi-Lagrangian fields)."""
        p = self.params
        ws = np.float32(p.settling_velocity)
        c = self._out_speed * dt / self.grid.cell_size   # of the projected velocity (``project``)
        if not c <= MAX_FLUX_SUBSTEPS * K.FLUX_CFL:   # also NaN
            raise FloatingPointError(
                f"dust flow too fast for the step: {self._out_speed:.3g} m/s out of one cell of "
                f"{self.grid.cell_size:g} m in dt = {dt:g} s is a Courant number of {c:.3g}; the flux "
                f"advection would need more than {MAX_FLUX_SUBSTEPS} substeps (smaller steps, or smaller "
                f"source velocities / buoyancy)")
        n_sub = max(1, int(np.ceil(c / K.FLUX_CFL)))
        self.courant = c
        self.flux_substeps = n_sub
        s_sub = np.float32(dt / n_sub / self.grid.cell_size)
        # ping-pong so that the last substep writes _fields_out[0]: odd counts alternate
        # rho -> out -> rho ..., even counts start with rho -> tmp, then tmp -> out -> tmp ...
        src, dst, other = self._fields[0], self._fields_out[0], self._rho_tmp
        if n_sub % 2 == 0:
            seq = [src, other] + [dst, other] * ((n_sub - 2) // 2) + [dst]
        else:
            seq = [src] + [dst, src] * ((n_sub - 1) // 2) + [dst]
        dep0 = float(self.deposited.sum())
        lost = flushed = 0.0
        nz = src.shape[0]
        occ, occ_out = self._occ   # occ: the row occupancy of seq[0], from project()
        for i in range(n_sub):
            K.flux_z_faces(seq[i], self.w, s_sub, ws, self._open, occ, self._speed, self._fz)
            K.flux_update(seq[i], seq[i + 1], self.u, self.v, self._fz, s_sub, self._open, self._open,
                          occ, occ_out, self._speed, self.deposited, self._slab, self._slab2)
            occ, occ_out = occ_out, occ
            lost += float(self._slab[:nz].sum())
            flushed += float(self._slab2[:nz].sum())
        vol = self.grid.cell_volume
        self.mass_outflow += lost * vol
        self.mass_flushed += flushed * vol
        self.mass_deposited += (float(self.deposited.sum()) - dep0) * vol

    # ---------------------------------------------------------------- encodings
    def encode(self, encoding="float32"):
        """Density as bytes for DustGrid.msg: returns (encoding id, scale, uint8 array).

        'float32': little-endian float32 kg/m^3 (scale 1); 'float16': IEEE half
        (values above 65504 saturate); 'uint8': q = round(rho / scale) with
        scale = max(rho) / 255 (scale 0 for an empty grid).  x fastest."""
        enc = _ENC_NAMES.get(encoding, encoding)
        rho = self._fields[0]
        if enc == ENCODING_FLOAT32:
            return enc, 1.0, np.frombuffer(rho.astype("<f4").tobytes(), dtype=np.uint8)
        if enc == ENCODING_FLOAT16:
            return enc, 1.0, np.frombuffer(to_float16(np.minimum(rho, 65504.0)).tobytes(), dtype=np.uint8)
        if enc == ENCODING_UINT8:
            mx = float(rho.max())
            scale = mx / 255.0 if mx > 0 else 0.0
            q = np.zeros(rho.shape, np.uint8) if scale == 0 else np.clip(np.rint(rho / scale), 0, 255).astype(np.uint8)
            return enc, scale, q.reshape(-1)
        raise ValueError(f"unknown encoding {encoding!r}")

    def encode_detail(self, encoding=None, cutoff: float = 0.0, encoded=None):
        """Detail coordinates of the layer with the larger weight as float16 bytes,
        u v w per cell, x fastest (DustGrid.msg ``detail``); empty without detail.

        With ``encoding`` (the density's, as ``encode`` sends it), the coordinates are 0 in
        every cell farther than one cell (26-neighbourhood) from a cell whose encoded density
        is > ``cutoff`` x the grid's largest. A renderer reads the detail only where the
        trilinear density is > 0, which takes the same 8 cells as the trilinear detail, so
        with ``cutoff`` 0 the image is unchanged; the grid is mostly empty and the zeros
        compress to nothing. A cutoff > 0 also drops the texture of the faint halo that
        diffusion spreads around a plume: there the detail's factor (1 +- strength) acts on
        a density below cutoff x the largest, and the density itself is still sent.
        ``encoded``: ``encode(encoding)``'s result when the caller has it (not redone)."""
        if not self.params.detail:
            return np.zeros(0, np.uint8)
        layer = int(np.argmax(self.detail_weights))
        c = self.detail_coords[layer]            # (3, nz, ny, nx)
        if encoding is None:
            inter = to_float16(np.ascontiguousarray(np.moveaxis(c, 0, -1)))   # (nz, ny, nx, 3)
        else:
            nx, ny, nz = self.grid.dims
            enc, scale, data = encoded if encoded is not None else self.encode(encoding)
            rho = decode(enc, scale, data, (nx, ny, nz)).T                  # (nz, ny, nx)
            keep = dilate26(rho > cutoff * float(rho.max(initial=0.0)))
            # only the kept cells are gathered and converted (a plume fills a few % of the grid)
            inter = np.zeros((nz, ny, nx, 3), "<f2")
            inter[keep] = to_float16(c[:, keep].T)
        return np.frombuffer(inter.tobytes(), dtype=np.uint8)


def to_float16(x):
    """``x`` as little-endian IEEE half, bit for bit ``x.astype("<f2")`` (round to nearest
    even, overflow to inf), without numpy's slow path for results below the smallest normal
    half 2**-14: ~20x slower per value, and a dust plume that diffuses fills the grid with
    them (the soak's dust_node encode grew from 3 to 11 ms a frame). Those are done here as
    integers: a subnormal half's bits are round(|x| / 2**-24), 1024 being 2**-14 itself."""
    x = np.asarray(x)
    small = np.abs(x) < 2.0 ** -14                      # NaN compares False: the normal path
    out = np.where(small, 0.0, x).astype("<f2")
    if small.any():
        xs = x[small]
        bits = np.rint(np.abs(xs) * 2.0 ** 24).astype(np.uint16)  # exact: power-of-two scale, rint is half-even
        out.view(np.uint16)[small] = bits | (np.signbit(xs).astype(np.uint16) << 15)
    return out


def dilate26(mask):
    """``mask`` (3-D bool) grown by one cell in all 26 directions (edges clamp)."""
    m = np.pad(mask, 1)
    out = np.zeros_like(m)
    for dz in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                out |= np.roll(m, (dz, dy, dx), axis=(0, 1, 2))
    return out[1:-1, 1:-1, 1:-1]


def decode(encoding, scale, data, dims, half=False):
    """Inverse of ``DustSim.encode``: (nx, ny, nz) float32 density (x fastest in memory); with
    ``half``, float16 data stays float16 (the same values: a renderer uploads it as it is)."""
    nx, ny, nz = dims
    data = np.asarray(data, dtype=np.uint8)
    if encoding == ENCODING_FLOAT32:
        a = np.frombuffer(data.tobytes(), dtype="<f4")
    elif encoding == ENCODING_FLOAT16:
        a = np.frombuffer(data.tobytes(), dtype="<f2")
        a = a if half else a.astype(np.float32)
    elif encoding == ENCODING_UINT8:
        a = data.astype(np.float32) * np.float32(scale)
    else:
        raise ValueError(f"unknown encoding {encoding}")
    return a.reshape(nz, ny, nx).T
