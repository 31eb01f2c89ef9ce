"""The EDEM fast paths against their scalar reference laws (core/edem/laws.py), bit for bit:
the 4-lane pore-spring rows (intrinsics._spring_rows4, through spring_pass) against
laws.spring_row1, the element's gather of the rows (intrinsics._gather_rows) against
laws.gather_rows1, the fracture radius against core.laws.bond_r_max, and the scalar fma
against exact rational arithmetic. (_integrate4 against _integrate1: test_edem_physics.py.)"""
from fractions import Fraction

import numba
import numpy as np

from destruction_sim.core import laws as core_laws
from destruction_sim.core.edem import intrinsics, laws
from destruction_sim.core.edem import kernels as K


def _bits(a):
    """The float64 array's bit patterns (so -0.0 != 0.0 and any NaN compares as its bits)."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@numba.njit
def _fma_many(x, y, z, out):
    for k in range(x.shape[0]):
        out[k] = intrinsics.fma(x[k], y[k], z[k])


def test_scalar_fma_rounds_once():
    # x y + z exactly (rationals), rounded once to float64: the llvm.fma the scalar spring
    # law uses where the vector code fuses; cases where the unfused sum differs are included
    rng = np.random.default_rng(3)
    x = rng.normal(size=400) * 10.0 ** rng.integers(-8, 8, 400)
    y = rng.normal(size=400) * 10.0 ** rng.integers(-8, 8, 400)
    z = -(x * y) * (1 + rng.normal(size=400) * 1e-12)     # near-cancellation: fusing matters
    z[::3] = rng.normal(size=len(z[::3]))
    out = np.empty(400)
    _fma_many(x, y, z, out)
    want = np.array([float(Fraction(a) * Fraction(b) + Fraction(c)) for a, b, c in zip(x, y, z)])
    np.testing.assert_array_equal(_bits(out), _bits(want))
    assert np.count_nonzero(out != x * y + z) > 50


def _spring_state(rng, n=60, S=203):
    """Random elements and springs: small rotations of either sign, rest offsets near the
    current ones, so that some springs stay, some break by stretch and some (object 1,
    a small break angle) by rotation; some springs not intact."""
    pos = rng.normal(size=(n, 3)) * 0.05
    vel = rng.normal(size=(n, 3))
    omega = rng.normal(size=(n, 3)) * 10.0
    quat = np.zeros((n, 4))
    quat[:, :3] = rng.normal(size=(n, 3)) * 1e-3
    quat[:, 3] = 1.0
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    quat[::3] *= -1.0                     # the same rotation, the other sign
    ends = np.empty((S, 2), np.int32)
    for s in range(S):
        a, b = rng.choice(n, 2, replace=False)
        ends[s] = (min(a, b), max(a, b))
    rest = (pos[ends[:, 1]] - pos[ends[:, 0]]) + rng.normal(size=(S, 3)) * 1e-4
    geom = np.empty((S, 4))
    geom[:, :3] = rest
    geom[:, 3] = (0.004 * np.linalg.norm(rest, axis=1)) ** 2 * rng.uniform(0.2, 3.0, S)
    obj = (np.arange(n) % 2).astype(np.int32)
    obj_const = np.array([[1.0e6, 20.0, np.cos(0.15 / 2), 0.0], [2.5e6, 5.0, np.cos(0.004 / 2), 0.0]])
    intact = (rng.random(S) < 0.85).astype(np.uint8)
    intact[8:12] = 0                      # a block of four with none intact
    return pos, vel, quat, omega, ends, geom, obj, obj_const, intact


@numba.njit
def _rows_by_the_scalar_law(pos, vel, quat, omega, ends, geom, obj, obj_const, intact, rows, broke, d2s, figs):
    """laws.spring_row1 for every spring; figs[s] = (|dx|, relative rotation angle) from
    its |dx|^2 and q_a . q_b, as spring_pass records them for a spring that breaks."""
    for s in range(ends.shape[0]):
        brk, d2, dot = laws.spring_row1(s, pos, vel, quat, omega, ends, geom, obj, obj_const, intact, rows)
        broke[s] = brk
        d2s[s] = d2
        figs[s, 0] = np.sqrt(d2)
        figs[s, 1] = 2.0 * np.arccos(min(dot, 1.0))


def test_spring_rows4_is_the_scalar_spring_law_bit_for_bit():
    # spring_pass (four springs per lane of _spring_rows4, any tail length) against
    # laws.spring_row1 spring by spring (its share of W_I by laws.spring_energy_sample): the same row bits,
    # the same breaks; the stretch and angle it records for the breaking ones from the
    # scalar law's |dx|^2 and q_a . q_b. Energies of a last substep: none (-1: a first
    # step) for some springs, earlier energies for the others
    rng = np.random.default_rng(17)
    st = _spring_state(rng)
    pos, vel, quat, omega, ends, geom, obj, obj_const, intact = st
    last = np.where(rng.random(len(ends)) < 0.3, -1.0, rng.uniform(0.0, 1e-3, len(ends)))
    for S in (203, 202, 201, 200):        # every tail length S mod 4
        e, g, it = ends[:S].copy(), geom[:S].copy(), intact[:S].copy()
        ref = np.full((S, 8), 7.0)
        ref[:, 7] = last[:S]
        brk, d2s, figs = np.zeros(S, np.uint8), np.zeros(S), np.zeros((S, 2))
        _rows_by_the_scalar_law(pos, vel, quat, omega, e, g, obj, obj_const, it, ref, brk, d2s, figs)
        assert 0 < np.count_nonzero(brk) < np.count_nonzero(it)
        assert np.count_nonzero(brk & (d2s > g[:, 3])) > 0 and np.count_nonzero(brk & (d2s <= g[:, 3])) > 0
        on = it != 0
        assert np.all(ref[on & (last[:S] < 0), 3] == ref[on & (last[:S] < 0), 7])    # a first step: e now
        assert np.all(ref[on & (last[:S] > 0), 3] != ref[on & (last[:S] > 0), 7])    # the mean differs
        for nth in (1, 3):
            rows = K.spring_rows(S)
            rows[:, 7] = last[:S]
            stretch, angle = np.zeros(S), np.zeros(S)
            broke = np.zeros(-(-S // 8) * 8, np.uint8)
            nb = K.spring_pass(pos, vel, quat, omega, e, g, obj, obj_const, it, rows, stretch, angle, broke,
                               np.ones(len(pos), np.uint8), (np.zeros(0, np.int64),) * 2, nth)   # all awake
            np.testing.assert_array_equal(_bits(rows), _bits(ref))
            assert nb == np.count_nonzero(brk)
            np.testing.assert_array_equal(broke[:S] != 0, brk != 0)
            np.testing.assert_array_equal(broke[:S][brk != 0], np.where(d2s > g[:, 3], 1, 2)[brk != 0])
            on = brk != 0
            np.testing.assert_array_equal(_bits(stretch[on]), _bits(figs[on, 0]))
            np.testing.assert_array_equal(_bits(angle[on]), _bits(figs[on, 1]))


@numba.njit
def _gathers(sp_row, sp_code, sp_ptr, start, vec, ref):
    for i in range(sp_ptr.shape[0] - 1):
        f = start[i]
        r = intrinsics._gather_rows(sp_row, sp_code, sp_ptr[i], sp_ptr[i + 1], f[0], f[1], f[2], f[3], f[4], f[5])
        for c in range(7):
            vec[i, c] = r[c]
        r = laws.gather_rows1(sp_row, sp_code, sp_ptr[i], sp_ptr[i + 1], f[0], f[1], f[2], f[3], f[4], f[5])
        for c in range(7):
            ref[i, c] = r[c]


def test_gather_rows_is_the_scalar_gather_bit_for_bit():
    # the element pass's sum of its springs' rows, two <4 x double> accumulators, against
    # the scalar loop over the same CSR slots in the same order (signs, zeros, empty rows)
    rng = np.random.default_rng(23)
    S, n = 300, 80
    rows = K.aligned_rows(S)
    rows[:, :7] = rng.normal(size=(S, 7)) * 10.0 ** rng.integers(-6, 3, (S, 1))
    rows[rng.random(S) < 0.2, :] = 0.0
    rows[::17, 0] = -0.0
    rows[:, 7] = rng.normal(size=S)       # read by the vector code and dropped
    counts = rng.integers(0, 14, n)
    counts[::9] = 0
    sp_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    sp_code = (2 * rng.integers(0, S, sp_ptr[-1]) + rng.integers(0, 2, sp_ptr[-1])).astype(np.int32)
    start = rng.normal(size=(n, 6))
    start[::5] = 0.0
    vec, ref = np.zeros((n, 7)), np.ones((n, 7))
    _gathers(rows, sp_code, sp_ptr, start, vec, ref)
    np.testing.assert_array_equal(_bits(vec), _bits(ref))
    # and the scalar gather is the plain sum it says (to rounding)
    i = int(np.argmax(counts))
    sl = slice(sp_ptr[i], sp_ptr[i + 1])
    sgn = np.where(sp_code[sl] & 1, -1.0, 1.0)[:, None]
    r = rows[sp_code[sl] >> 1]
    np.testing.assert_allclose(ref[i, :3], start[i, :3] + np.sum(sgn * r[:, :3], axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ref[i, 3], np.sum(r[:, 3]), rtol=1e-12, atol=1e-12)


@numba.njit
def _radii(w, m, c_b, out):
    for k in range(w.shape[0]):
        out[k] = laws.fracture_radius(w[k], m[k], c_b[k])


def test_fracture_radius_is_core_laws_bond_r_max():
    # the kernels' eq. (4) is core.laws.bond_r_max on the specific energy W_I / m, bit for bit
    rng = np.random.default_rng(29)
    w = 10.0 ** rng.uniform(-8, 2, 500)
    m = 10.0 ** rng.uniform(-6, 1, 500)
    c_b = rng.uniform(10.0, 1000.0, 500)
    out = np.empty(500)
    _radii(w, m, c_b, out)
    np.testing.assert_array_equal(_bits(out), _bits(core_laws.bond_r_max(core_laws.specific_energy(w, m), c_b)))
