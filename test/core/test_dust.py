"""Dust grid fluid: projection, advection, mass, buoyancy/settling, sources, encodings."""
import numpy as np
import pytest

from destruction_sim.core.dust import DustParams, DustSim, Grid
from destruction_sim.core.dust.sim import ENCODING_FLOAT16, ENCODING_FLOAT32, ENCODING_UINT8, decode, to_float16

N = 24


def grid(n=N):
    return Grid(origin=(0.0, 0.0, 0.0), cell_size=1.0 / n, dims=(n, n, n))


def random_velocity(sim, seed=0):
    rng = np.random.default_rng(seed)
    sim.u[:] = rng.normal(size=sim.u.shape)
    sim.v[:] = rng.normal(size=sim.v.shape)
    sim.w[:] = rng.normal(size=sim.w.shape)
    sim._enforce_walls()


def centre_of_mass_z(sim):
    r = sim.density_zyx.astype(np.float64)
    z = (np.arange(r.shape[0]) + 0.5) * sim.grid.cell_size
    return float((r.sum(axis=(1, 2)) * z).sum() / r.sum())


SOLVERS = [dict(pressure_solver="fft_tridiagonal"), dict(pressure_solver="fft_tridiagonal", dense_transform_max=0),
           dict(pressure_solver="fft3")]


@pytest.mark.parametrize("solver", SOLVERS, ids=["tridiagonal_dense_xy", "tridiagonal_pocketfft_xy", "fft3"])
@pytest.mark.parametrize("boundary", ["closed", "open"])
def test_projection_removes_divergence(boundary, solver):
    sim = DustSim(grid(), DustParams(boundary=boundary, detail=False, **solver))
    random_velocity(sim)
    from destruction_sim.core.dust import kernels as K
    div = np.zeros_like(sim.density_zyx)
    K.divergence(sim.u, sim.v, sim.w, np.float32(N), div)
    before = float(np.abs(div).max())
    assert before > 10.0
    sim.project()
    # stated tolerance: float32 rounding of a direct solve, 1e-5 of the initial divergence
    assert sim.max_divergence < 1e-5 * before
    # a divergence-free field is left alone
    u = sim.u.copy()
    sim.project()
    assert np.abs(sim.u - u).max() < 1e-5 * np.abs(u).max()
    # closed walls and the floor carry no normal flow
    assert np.all(sim.w[0] == 0)
    if boundary == "closed":
        assert np.all(sim.u[:, :, 0] == 0) and np.all(sim.w[-1] == 0)
    else:
        assert np.abs(sim.u[:, :, 0]).max() > 0  # open faces do carry flow


def test_step_reports_small_divergence_and_residual():
    sim = DustSim(grid(), DustParams(boundary="open"))
    sim.add_sources([[0.5, 0.5, 0.2]], [[2.0, 0.0, 3.0]], [0.01])
    for _ in range(5):
        sim.step(1 / 60)
        assert sim.max_divergence < 1e-3  # 1/s, against ~(3 m/s)/(1/24 m) = 72 1/s at the source
        assert sim.residual == pytest.approx(sim.max_divergence / 60)


def test_uniform_density_stays_uniform_under_advection():
    sim = DustSim(grid(), DustParams(boundary="closed", buoyancy=0.0, settling_velocity=0.0,
                                     conserve_mass=False, vorticity=2.0))
    random_velocity(sim, seed=3)
    sim.project()
    sim.density_zyx[:] = 0.25
    for _ in range(20):
        sim.step(1 / 60)
    assert np.abs(sim.density_zyx - 0.25).max() < 1e-5
    assert np.abs(sim.u).max() > 0.1  # the flow did move things


def test_uniform_velocity_stays_uniform_in_open_box():
    sim = DustSim(grid(), DustParams(boundary="open", buoyancy=0.0, vorticity=0.0, detail=False))
    sim.u[:] = 0.7
    sim.v[:] = -0.2
    for _ in range(10):
        sim.step(1 / 60)
    np.testing.assert_allclose(sim.u, 0.7, atol=1e-5)
    np.testing.assert_allclose(sim.v, -0.2, atol=1e-5)


@pytest.mark.parametrize("solver", SOLVERS, ids=["tridiagonal_dense_xy", "tridiagonal_pocketfft_xy", "fft3"])
@pytest.mark.parametrize("boundary", ["closed", "open"])
def test_projection_solvers_agree(boundary, solver):
    """The three direct solves give the same projected velocity (float32 rounding)."""
    out = []
    for kw in (solver, dict(pressure_solver="fft3")):
        sim = DustSim(Grid(origin=(0, 0, 0), cell_size=0.05, dims=(20, 16, 12)),
                      DustParams(boundary=boundary, detail=False, **kw))
        random_velocity(sim, seed=5)
        sim.project()
        out.append(sim.u.copy())
    assert np.abs(out[0] - out[1]).max() < 2e-6 * np.abs(out[1]).max()


@pytest.mark.parametrize("advection", ["semi_lagrangian", "maccormack"])
def test_mass_conserved_in_closed_box(advection):
    sim = DustSim(grid(), DustParams(boundary="closed", settling_velocity=0.0, density_dissipation=0.0,
                                     advection=advection, buoyancy=-8.0, density_advection="semi_lagrangian"))
    rng = np.random.default_rng(1)
    sim.add_sources(rng.uniform(0.3, 0.7, (30, 3)), rng.normal(size=(30, 3)) * 2.0, np.full(30, 1e-3),
                    splat=True)
    m0 = sim.total_mass()
    assert m0 == pytest.approx(0.03, rel=1e-6)
    for _ in range(200):
        sim.step(1 / 60)
    assert abs(sim.total_mass() - m0) / m0 < 1e-3
    assert np.all(sim.density_zyx >= 0)
    assert sim.mass_deposited == 0 and sim.mass_outflow == 0


def _jets(boundary="closed", speed=2.0, **kw):
    sim = DustSim(grid(), DustParams(boundary=boundary, settling_velocity=0.0, density_dissipation=0.0,
                                     buoyancy=-8.0, **kw))
    rng = np.random.default_rng(1)
    sim.add_sources(rng.uniform(0.3, 0.7, (30, 3)), rng.normal(size=(30, 3)) * speed, np.full(30, 1e-3),
                    splat=True)
    return sim


@pytest.mark.parametrize("advection", ["semi_lagrangian", "maccormack"])
def test_flux_density_conserves_mass_by_construction(advection):
    """The issue's test without any global correction: the flux form keeps the total to float32
    rounding (measured -3e-8 over the 200 steps), and the density stays >= 0."""
    sim = _jets(advection=advection, density_advection="flux", conserve_mass=True)
    m0 = sim.total_mass()
    assert m0 == pytest.approx(0.03, rel=1e-6)
    subs = []
    for _ in range(200):
        sim.step(1 / 60)
        assert sim.density_zyx.min() >= 0.0
        subs.append(sim.flux_substeps)
    assert abs(sim.total_mass() - m0) / m0 < 1e-6
    assert sim.mass_correction == 0.0   # conserve_mass only ever touches the semi-Lagrangian density
    assert sim.mass_deposited == 0 and sim.mass_outflow == 0
    assert max(subs) > 1   # the jets needed substeps


def test_semi_lagrangian_density_without_correction_loses_mass():
    """Why the flux form is the default: the same run, semi-Lagrangian, no correction."""
    sim = _jets(density_advection="semi_lagrangian", conserve_mass=False)
    m0 = sim.total_mass()
    for _ in range(200):
        sim.step(1 / 60)
    assert (sim.total_mass() - m0) / m0 < -0.1


def test_flux_density_stays_non_negative_at_high_courant():
    sim = _jets(boundary="open", speed=20.0)   # ~20 cells per step at the sources
    m0 = sim.total_mass()
    subs = 0
    for _ in range(30):
        sim.step(1 / 60)
        assert sim.density_zyx.min() >= 0.0
        assert sim.courant <= sim.flux_substeps * 0.99 + 1e-9
        subs = max(subs, sim.flux_substeps)
    assert subs > 3
    # what left through the open faces is counted exactly
    assert sim.total_mass() + sim.mass_outflow == pytest.approx(m0, rel=1e-5)


@pytest.mark.parametrize("density_advection", ["flux", "semi_lagrangian"])
def test_uniform_density_stays_uniform_either_scheme(density_advection):
    sim = DustSim(grid(), DustParams(boundary="closed", buoyancy=0.0, settling_velocity=0.0, conserve_mass=False,
                                     vorticity=2.0, density_advection=density_advection))
    random_velocity(sim, seed=4)
    sim.project()
    sim.density_zyx[:] = 0.25
    for _ in range(20):
        sim.step(1 / 60)
    assert np.abs(sim.density_zyx - 0.25).max() < 1e-5


def _puff(buoyancy, settling, boundary="closed", **kw):
    sim = DustSim(grid(), DustParams(boundary=boundary, buoyancy=buoyancy, settling_velocity=settling,
                                     vorticity=0.0, detail=False, **kw))
    sim.add_sources([[0.5, 0.5, 0.5]], [[0, 0, 0]], [1e-3], splat=True)
    z0 = centre_of_mass_z(sim)
    for _ in range(60):
        sim.step(1 / 60)
    return sim, z0, centre_of_mass_z(sim)


def test_puff_rises_or_sinks_with_its_buoyancy_sign():
    _, z0, z_up = _puff(+50.0, 0.0)
    _, _, z_down = _puff(-50.0, 0.0)
    assert z_up > z0 + 0.05
    assert z_down < z0 - 0.05


def test_dense_dust_falls_no_faster_than_free_fall():
    # 1e4 kg/m^3 in one cell: the linear law alone would add 8.2e4 m/s per 1/60 s step; the
    # cap (g) bounds the fall by g t, and the flux advection needs only a few substeps
    sim = DustSim(grid(), DustParams(boundary="closed", vorticity=0.0, settling_velocity=0.0, detail=False))
    h = sim.grid.cell_size
    sim.add_sources([[0.5, 0.5, 0.8]], [[0, 0, 0]], [1e4 * h ** 3])
    m0 = sim.total_mass()
    t = 0.0
    for _ in range(30):
        sim.step(1 / 60)
        t += 1 / 60
        assert np.abs(sim.w).max() <= 9.81 * t * 1.001
        assert sim.flux_substeps <= 4
    assert centre_of_mass_z(sim) < 0.8 - 0.05      # it fell
    assert sim.total_mass() == pytest.approx(m0, rel=1e-5)


def test_buoyancy_cap_leaves_thin_dust_exactly_as_the_linear_law():
    runs = []
    for cap in (9.81, 1e6):
        sim = DustSim(grid(), DustParams(boundary="closed", buoyancy=-8.0, max_buoyancy_acceleration=cap,
                                         detail=False))
        sim.add_sources([[0.5, 0.5, 0.5]], [[0, 0, 0]], [1e-4], splat=True)
        assert 8.0 * sim.density.max() < 9.81       # the linear regime throughout
        for _ in range(30):
            sim.step(1 / 60)
        runs.append(sim)
    a, b = runs
    assert np.array_equal(a.density, b.density) and np.array_equal(a.w, b.w)
    assert np.abs(a.w).max() > 0.01                 # it moved


def test_a_step_that_would_need_unbounded_flux_substeps_is_refused():
    sim = DustSim(grid(), DustParams(boundary="closed", vorticity=0.0, buoyancy=0.0, detail=False))
    sim.add_sources([[0.5, 0.5, 0.5]], [[0, 0, 0]], [1e-3])
    random_velocity(sim)
    for f in (sim.u, sim.v, sim.w):
        f *= 1e3   # ~1e3 m/s; not what the solver makes from its own sources, but a caller could
    with pytest.raises(FloatingPointError, match="Courant number"):
        sim.step(10.0)


@pytest.mark.parametrize("density_advection", ["flux", "semi_lagrangian"])
def test_settling_moves_dust_down_at_the_settling_speed_and_deposits_it(density_advection):
    ws = 0.2
    sim, z0, z1 = _puff(0.0, ws, density_advection=density_advection)
    assert z1 - z0 == pytest.approx(-ws * 1.0, rel=0.05)   # 60 steps of 1/60 s
    assert sim.mass_deposited < 0.01 * 1e-3  # only the upwind scheme's numerical spread has landed
    for _ in range(240):
        sim.step(1 / 60)
    assert sim.mass_deposited > 0.1 * 1e-3
    assert sim.total_mass() + sim.mass_deposited == pytest.approx(1e-3, rel=1e-4)
    assert sim.deposited_mass() == pytest.approx(sim.mass_deposited, rel=1e-9)


def test_open_box_lets_dust_out_and_counts_it():
    sim = DustSim(grid(), DustParams(boundary="open", buoyancy=0.0, settling_velocity=0.0, vorticity=0.0))
    sim.add_sources([[0.8, 0.5, 0.5]], [[0, 0, 0]], [1e-3], splat=True)
    sim.u[:] = 2.0
    for _ in range(40):
        sim.step(1 / 60)
    assert sim.total_mass() < 0.2e-3
    assert sim.total_mass() + sim.mass_outflow == pytest.approx(1e-3, rel=1e-5)   # flux form: exact


def test_sources_go_into_the_nearest_cell_and_set_its_velocity():
    g = Grid(origin=(-1.0, 0.0, 0.0), cell_size=0.1, dims=(20, 10, 8))
    sim = DustSim(g, DustParams(detail=False))
    sim.add_sources([[-0.65, 0.32, 0.41]], [[1.0, -2.0, 3.0]], [0.5])
    i, j, k = 3, 3, 4
    d = sim.density
    assert d.shape == (20, 10, 8)
    assert d[i, j, k] == pytest.approx(0.5 / 0.001, rel=1e-6)
    assert np.count_nonzero(d) == 1
    assert sim.total_mass() == pytest.approx(0.5, rel=1e-6)
    assert sim.u[k, j, i] == sim.u[k, j, i + 1] == 1.0
    assert sim.v[k, j, i] == sim.v[k, j + 1, i] == -2.0
    assert sim.w[k, j, i] == sim.w[k + 1, j, i] == 3.0
    # flat order x fastest
    flat = sim.density_zyx.reshape(-1)
    assert flat[i + 20 * (j + 10 * k)] == d[i, j, k]
    assert g.flat_index([[i, j, k]])[0] == i + 20 * (j + 10 * k)
    # splat conserves the amount too
    sim.add_sources([[0.0, 0.5, 0.5]], [[0, 0, 0]], [0.25], splat=True)
    assert sim.total_mass() == pytest.approx(0.75, rel=1e-6)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_to_float16_is_numpys_cast_bit_for_bit(dtype):
    """The fast half conversion against numpy's astype: every half value, the midpoints
    between neighbours (ties: round half to even), points just beside them, both signs,
    values below the smallest subnormal, overflow, inf and NaN."""
    h = np.arange(0x7C00, dtype=np.uint16).view(np.float16).astype(np.float64)   # every finite half >= 0
    mid = 0.5 * (h[1:] + h[:-1])
    x = np.concatenate([h, mid, np.nextafter(mid, 0), np.nextafter(mid, 1e9), [2.0 ** -26, 1e-30, 65519.0,
                        65520.0, 1e6, np.inf, np.nan]])
    x = np.concatenate([x, -x]).astype(dtype)
    assert np.array_equal(to_float16(x).view(np.uint16), x.astype("<f2").view(np.uint16))
    assert to_float16(x.reshape(2, -1)).shape == (2, x.size // 2)


def test_encodings_round_trip():
    sim = DustSim(grid(8), DustParams(detail=False))
    rng = np.random.default_rng(0)
    sim.density_zyx[:] = rng.uniform(0, 3.0, sim.density_zyx.shape)
    for name, enc_id, tol in (("float32", ENCODING_FLOAT32, 0), ("float16", ENCODING_FLOAT16, 2e-3),
                              ("uint8", ENCODING_UINT8, None)):
        enc, scale, data = sim.encode(name)
        assert enc == enc_id and data.dtype == np.uint8
        back = decode(enc, scale, data, sim.grid.dims)
        assert back.shape == sim.density.shape and back.dtype == np.float32
        kept = decode(enc, scale, data, sim.grid.dims, half=True)     # float16 stays float16, else as before
        assert kept.dtype == (np.float16 if name == "float16" else np.float32)
        assert np.array_equal(kept.astype(np.float32), back)
        err = np.abs(back - sim.density).max()
        if tol is None:
            assert err <= 0.5 * scale + 1e-7 and scale == pytest.approx(sim.density.max() / 255)
        else:
            assert err <= tol * sim.density.max()
    assert len(sim.encode("uint8")[2]) == 8 ** 3 and len(sim.encode("float16")[2]) == 2 * 8 ** 3


@pytest.mark.parametrize("backtrace", ["rk2", "euler"])
def test_detail_coordinates_advect_and_reset(backtrace):
    sim = DustSim(grid(), DustParams(boundary="open", buoyancy=0.0, vorticity=0.0, detail=True,
                                     detail_period=0.5, detail_backtrace=backtrace))
    sim.u[:] = 0.6
    c0 = sim.detail_coords[0, 0].copy()
    for _ in range(6):
        sim.step(1 / 60)
    shift = 0.6 * 6 / 60 * N  # cells
    mid = sim.detail_coords[0, 0][:, :, 5:-5]
    np.testing.assert_allclose(mid, c0[:, :, 5:-5] - shift, atol=1e-3)  # float32 coords
    w = sim.detail_weights
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    for _ in range(25):  # past the period: layer 0 was reset to the rest position
        sim.step(1 / 60)
    assert np.abs(sim.detail_coords[0, 0] - c0).max() < 0.6 * 2 / 60 * N + 1e-4
    assert len(sim.encode_detail()) == 2 * 3 * N ** 3


def test_fit_to_scene():
    g = Grid.fit_to_scene((-0.5, -0.2, 0.0), (0.5, 0.3, 1.0), resolution=64, margin=0.1, floor_z=0.0)
    assert g.dims == (64, 64, 64)
    assert np.all(g.lo <= [-0.5, -0.2, 0.0]) and np.all(g.hi >= [0.5, 0.3, 1.0])
    assert g.origin[2] == 0.0
    g2 = Grid.fit_to_scene((0, 0, 0), (2.0, 1.0, 0.5), resolution=32, margin=0.0, cubic=False)
    assert g2.dims == (32, 16, 8) and g2.cell_size == pytest.approx(2.0 / 32)


@pytest.mark.parametrize("encoding", ["float16", "uint8"])
def test_detail_is_zeroed_only_where_no_trilinear_sample_sees_dust(encoding):
    """encode_detail(encoding) keeps the coordinates of every cell within one cell (26
    neighbours) of a cell whose *encoded* density is > 0, and zeroes the rest."""
    from scipy.ndimage import binary_dilation
    sim = DustSim(grid(), DustParams(boundary="open", buoyancy=0.0, vorticity=0.0, detail=True))
    rho = sim._fields[0]
    rho[:] = 0.0
    rho[5:9, 10:12, 3:15] = 2e-3
    rho[20, 2, 7] = 1e-9              # below float16's smallest subnormal and uint8's step: not seen
    sim.u[:] = 0.3
    sim.step(1 / 60)                  # advected coordinates, not the identity
    full = np.frombuffer(sim.encode_detail().tobytes(), "<f2").reshape(N, N, N, 3)
    kept = np.frombuffer(sim.encode_detail(encoding).tobytes(), "<f2").reshape(N, N, N, 3)
    enc, scale, data = sim.encode(encoding)
    seen = decode(enc, scale, data, (N, N, N)).T > 0
    near = binary_dilation(seen, structure=np.ones((3, 3, 3), bool))
    assert 0 < near.mean() < 0.5
    np.testing.assert_array_equal(kept[near], full[near])
    assert not kept[~near].any() and full[~near].any()


def test_detail_cutoff_keeps_the_coordinates_around_the_dense_dust_only():
    """encode_detail(encoding, cutoff) keeps the coordinates within one cell of the cells
    denser than cutoff x the densest and zeroes those of the faint halo beyond."""
    from scipy.ndimage import binary_dilation
    sim = DustSim(grid(), DustParams(boundary="open", buoyancy=0.0, vorticity=0.0, detail=True))
    rho = sim._fields[0]
    rho[:] = 0.0
    rho[4:12, 8:14, 2:16] = 5e-7      # the halo, 2.5e-4 x the plume
    rho[6:9, 10:12, 4:12] = 2e-3      # the plume
    sim.u[:] = 0.3
    sim.step(1 / 60)
    full = np.frombuffer(sim.encode_detail().tobytes(), "<f2").reshape(N, N, N, 3)
    kept = np.frombuffer(sim.encode_detail("float16", 1e-3).tobytes(), "<f2").reshape(N, N, N, 3)
    enc, scale, data = sim.encode("float16")
    d = decode(enc, scale, data, (N, N, N)).T
    near = binary_dilation(d > 1e-3 * d.max(), structure=np.ones((3, 3, 3), bool))
    halo = (d > 0) & ~near
    assert near.any() and halo.sum() > near.sum()
    np.testing.assert_array_equal(kept[near], full[near])
    assert not kept[~near].any() and full[halo].any()
