"""Eqs. (3)-(7) against hand-computed values."""
import numpy as np
import pytest

from destruction_sim.core import laws


def test_fracture_energy_hand_values():
    # two springs, k_p = 100 N/m, stretches 0.01 m and (0.02, 0, 0.01) m
    dx = np.array([[0.01, 0.0, 0.0], [0.02, 0.0, 0.01]])
    # 50 * (1e-4) + 50 * (4e-4 + 1e-4) = 0.005 + 0.025
    assert laws.fracture_energy(100.0, dx) == pytest.approx(0.03, rel=1e-12)


def test_fracture_energy_per_element_sums_both_ends_and_skips_broken():
    springs = np.array([[0, 1], [1, 2], [0, 2]])
    dx = np.array([[0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3]])
    w = laws.fracture_energy_per_element(4, springs, 2.0, dx, intact=[True, True, False])
    # spring energies: 0.01, 0.04, (0.09 broken)
    np.testing.assert_allclose(w, [0.01, 0.05, 0.04, 0.0], rtol=1e-12)


def test_bond_r_max_hand_value():
    assert laws.bond_r_max(100.0, 10.0) == pytest.approx(0.01, rel=1e-12)
    assert laws.bond_r_max(0.0, 10.0) == np.inf


def test_bond_constant_conversion_matches_engineering_units():
    w_i = 14.4  # granite
    c_b = laws.bond_c_b_from_work_index(w_i)
    assert c_b == pytest.approx(39.683 * w_i, rel=1e-4)
    for p80_m in (1e-5, 1e-3, 0.017):
        w_kwh = laws.bond_work_kwh_per_short_ton(w_i, p80_m * 1e6)
        w_si = w_kwh * 3.6e6 / 907.18474
        assert c_b / np.sqrt(p80_m) == pytest.approx(w_si, rel=1e-12)
    # docs/paper_notes.md: an element of r = 0.017 m of granite shatters only above ~4.4 kJ/kg
    assert laws.bond_energy_for_size(0.017, c_b) == pytest.approx(4383.0, rel=1e-3)
    assert laws.bond_r_max(laws.bond_energy_for_size(0.017, c_b), c_b) == pytest.approx(0.017)


def test_gaudin_schuhmann_sizes_hand_values():
    # N = 2, R_dust = 1, R_max = 4, m = 1: R(1) = ((1 + 1/16) / 2)^(-1/2) = sqrt(32/17)
    r = laws.gaudin_schuhmann_sizes(2, 1.0, 4.0, 1.0)
    np.testing.assert_allclose(r, [np.sqrt(32.0 / 17.0), 4.0], rtol=1e-12)
    # m = 0.5, N = 3, R_dust = 1e-6, R_max = 1e-2 against the formula written out
    n = np.arange(1, 4)
    a = 2.5
    expect = (((3 - n) * (1e-6) ** -a + n * (1e-2) ** -a) / 3) ** (-1 / a)
    np.testing.assert_allclose(laws.gaudin_schuhmann_sizes(3, 1e-6, 1e-2, 0.5), expect, rtol=1e-10)


def test_sizes_ascending_within_bounds():
    for n in (1, 4, 14, 40):
        r = laws.gaudin_schuhmann_sizes(n, 1e-6, 3e-3, 0.7)
        assert np.all(np.diff(r) > 0)
        assert r[0] > 1e-6 and r[-1] == pytest.approx(3e-3, rel=1e-12)


def test_mass_fractions_plus_dust_are_one_and_follow_gs():
    r_dust, r_max, m, n = 1e-6, 1e-3, 0.6, 15
    f = laws.debris_mass_fractions(n, r_dust, r_max, m)
    p = laws.dust_fraction(r_dust, r_max, m)
    assert np.all(f > 0)
    assert p + f.sum() == pytest.approx(1.0, abs=1e-14)
    r = laws.gaudin_schuhmann_sizes(n, r_dust, r_max, m)
    np.testing.assert_allclose(p + np.cumsum(f), (r / r_max) ** m, rtol=1e-12)


def test_dust_fraction_hand_value_and_eq7_equals_eq6():
    assert laws.dust_fraction(1e-6, 1e-2, 0.5) == pytest.approx(0.01, rel=1e-12)
    c_b = laws.bond_c_b_from_work_index(14.4)
    r_dust = 1e-6
    for w in (5e3, 2e4, 1e6):
        for m in (0.3, 0.7, 1.0):
            p7 = laws.dust_fraction_from_energy(w, c_b, r_dust, m)
            p6 = laws.dust_fraction(r_dust, laws.bond_r_max(w, c_b), m)
            assert p7 == pytest.approx(p6, rel=1e-12)
    # C = (R_dust / C_B^2)^m by hand
    assert laws.dust_coefficient(1e-6, 10.0, 0.5) == pytest.approx((1e-6 / 100.0) ** 0.5)
    # saturation: R_max below R_dust means everything is dust
    assert laws.dust_fraction(1e-6, 1e-7, 0.5) == 1.0
