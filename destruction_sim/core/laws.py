"""Comminution laws of the paper (Imagire et al. 2009, Sect. 3.2-3.3, Appendix).

Plain, vectorised numpy functions; every argument may be a scalar or an array
(broadcasting as numpy does).  Units are SI unless a docstring says otherwise.

Equations
---------
(3)  W_I = sum_K k_p / 2 |dx_KI|^2               fracture energy of element I
(4)  R_max = (C_B / W_I)^2                        Bond's law with R_f -> infinity
(5)  R(n) = (((N - n) R_dust^-(3-m) + n R_max^-(3-m)) / N)^(-1/(3-m))
(6)  P = (R_dust / R_max)^m                       dust mass fraction
(7)  P = C W_I^(2m),  C = (R_dust / C_B^2)^m

Units of W in Bond's law (the paper leaves them open)
-----------------------------------------------------
Bond's law is stated per unit mass: W [kWh/short ton] = 10 W_i (1/sqrt(P80 [um])
- 1/sqrt(F80 [um])).  We take W per unit mass in SI (J/kg) and sizes in metres, so
C_B has units J kg^-1 m^(1/2) and ``bond_c_b_from_work_index`` converts a published
work index (kWh per short ton) into it: 1 kWh/short ton = 3.6e6 J / 907.18474 kg
= 3968.3 J/kg and 1/sqrt(P [um]) = 1e-3 / sqrt(P [m]), so
C_B = 10 * 3968.3 * 1e-3 * W_i = 39.683 W_i.  Callers therefore pass the
*specific* fracture energy W_I / M (``specific_energy``) to ``bond_r_max`` and
``dust_fraction_from_energy``; the formulas themselves do not care which unit
system is used as long as W and C_B agree.
"""
from __future__ import annotations

import numpy as np

#: J/kg in one kWh per short ton (3.6e6 J / 907.18474 kg).
KWH_PER_SHORT_TON = 3.6e6 / 907.18474
#: C_B [J kg^-1 m^0.5] per unit of Bond work index W_i [kWh/short ton].
BOND_SI_FACTOR = 10.0 * KWH_PER_SHORT_TON * 1e-3

#: Bond work indices [kWh/short ton] as commonly quoted from Bond's tables.
WORK_INDEX = {
    "granite": 14.4,
    "limestone": 11.6,
    "basalt": 20.4,
    "quartzite": 12.2,
    "cement_clinker": 13.5,
}


def spring_energy(k_p, dx):
    """Energy of pore springs, k_p / 2 |dx|^2 [J].

    k_p: spring constant [N/m], scalar or (S,).  dx: change of the relative
    position with respect to the initial state [m], shape (..., 3).
    Returns an array of shape dx.shape[:-1].
    """
    dx = np.asarray(dx, dtype=np.float64)
    return 0.5 * np.asarray(k_p, dtype=np.float64) * np.einsum("...i,...i->...", dx, dx)


def fracture_energy(k_p, dx):
    """Eq. (3) for one element: W_I = sum_K k_p / 2 |dx_KI|^2 [J].

    dx: (K, 3) stretches [m] of the element's intact pore springs (or (..., K, 3)
    for a batch of elements with K springs each); k_p [N/m] scalar or (K,).
    """
    return np.sum(spring_energy(k_p, dx), axis=-1)


def fracture_energy_per_element(n_elements, spring_elements, k_p, dx, intact=None):
    """Eq. (3) for all elements at once [J], shape (n_elements,).

    spring_elements: (S, 2) element pair of each spring; dx: (S, 3) stretch of
    each spring [m] (dx_KI = -dx_IK, the energy is the same for both ends);
    k_p: scalar or (S,) [N/m]; intact: optional (S,) bool, springs that count.
    Each spring's energy is added to both of its elements, as eq. (3) sums over
    the springs of element I.
    """
    e = spring_energy(np.broadcast_to(k_p, (len(dx),)), dx)
    se = np.asarray(spring_elements, dtype=np.int64).reshape(-1, 2)
    if intact is not None:
        e = np.where(np.asarray(intact, dtype=bool), e, 0.0)
    w = np.bincount(se[:, 0], weights=e, minlength=n_elements)
    w += np.bincount(se[:, 1], weights=e, minlength=n_elements)
    return w


def specific_energy(w, mass):
    """W_I / M [J/kg]: the per-mass energy Bond's law takes (see module doc)."""
    return np.asarray(w, dtype=np.float64) / np.asarray(mass, dtype=np.float64)


def bond_r_max(w, c_b):
    """Eq. (4): maximum debris size R_max = (C_B / W)^2 [m].

    w: specific fracture energy [J/kg] (> 0; W = 0 gives +inf, i.e. no fracture);
    c_b: Bond constant [J kg^-1 m^0.5].
    """
    w = np.asarray(w, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return (np.asarray(c_b, dtype=np.float64) / w) ** 2


def bond_energy_for_size(r, c_b):
    """Inverse of eq. (4): specific energy [J/kg] that gives R_max = r [m]."""
    return np.asarray(c_b, dtype=np.float64) / np.sqrt(np.asarray(r, dtype=np.float64))


def bond_c_b_from_work_index(w_i):
    """C_B [J kg^-1 m^0.5] from Bond's work index W_i [kWh/short ton].

    C_B = 10 W_i * 3968.3 J/kg * 1e-3 m^0.5 = 39.683 W_i (see module doc).
    """
    return BOND_SI_FACTOR * np.asarray(w_i, dtype=np.float64)


def bond_work_kwh_per_short_ton(w_i, p80_um, f80_um=np.inf):
    """Bond's law in its engineering units: W = 10 W_i (1/sqrt(P80) - 1/sqrt(F80)).

    Sizes in micrometres, result in kWh per short ton.  Used to check the SI
    conversion of ``bond_c_b_from_work_index``.
    """
    return 10.0 * np.asarray(w_i, dtype=np.float64) * (
        1.0 / np.sqrt(np.asarray(p80_um, dtype=np.float64))
        - 1.0 / np.sqrt(np.asarray(f80_um, dtype=np.float64)))


def gaudin_schuhmann_sizes(n_debris, r_dust, r_max, m):
    """Eq. (5): sizes R(n) [m] of the N debris of one broken element, n = 1..N.

    Choice of the n range: the Appendix fixes R(0) = R_dust and R(N) = R_max.
    n = 0 is the dust boundary (the mass below R_dust goes to the dust grid,
    eq. 6), so the debris are n = 1..N: the largest piece is exactly R_max and
    the smallest lies strictly between R_dust and R(2).  Returns (N,) ascending.
    r_dust < r_max required; m in (0, 1] (any m < 3 is accepted).
    """
    n_debris = int(n_debris)
    if n_debris <= 0:
        return np.zeros(0)
    a = 3.0 - float(m)
    n = np.arange(1, n_debris + 1, dtype=np.float64)
    # work with R/R_max: avoids overflow of R_dust^-(3-m) for micrometre sizes
    q = (float(r_dust) / float(r_max)) ** (-a)
    x = ((n_debris - n) * q + n) / n_debris
    return float(r_max) * x ** (-1.0 / a)


def gaudin_schuhmann_cdf(r, r_max, m):
    """Gaudin-Schuhmann cumulative mass fraction below size r: (r / R_max)^m, clipped to 1."""
    return np.minimum(np.asarray(r, dtype=np.float64) / np.asarray(r_max, dtype=np.float64), 1.0) ** np.asarray(m, dtype=np.float64)


def debris_mass_fractions(n_debris, r_dust, r_max, m):
    """Mass fraction of each of the N debris of eq. (5), shape (N,); sums to 1 - P.

    The Appendix derives eq. (5) from the continuous limit: debris n stands for
    the slice (n-1, n] of the size distribution, whose mass is the Gaudin-
    Schuhmann mass between R(n-1) and R(n) (R(0) = R_dust):
        f_n = (R(n)/R_max)^m - (R(n-1)/R_max)^m.
    With the dust fraction P = (R_dust/R_max)^m (eq. 6) the element's mass is
    split exactly, P + sum f_n = 1, and the cumulative mass fraction below any
    debris size R(n), dust included, is exactly (R(n)/R_max)^m.  (Masses
    proportional to R^3 would not follow the distribution: for N ~ 15 pieces
    and R_dust/R_max ~ 1e-4 nearly all pieces lie near R_dust.)
    """
    r = gaudin_schuhmann_sizes(n_debris, r_dust, r_max, m)
    if len(r) == 0:
        return r
    edges = np.concatenate([[float(r_dust)], r]) / float(r_max)
    c = edges ** float(m)
    f = np.diff(c)
    return f


def dust_fraction(r_dust, r_max, m):
    """Eq. (6): dust mass fraction P = (R_dust / R_max)^m, clipped to [0, 1]."""
    r_dust = np.asarray(r_dust, dtype=np.float64)
    r_max = np.asarray(r_max, dtype=np.float64)
    return np.minimum(r_dust / r_max, 1.0) ** np.asarray(m, dtype=np.float64)


def dust_coefficient(r_dust, c_b, m):
    """C = (R_dust / C_B^2)^m of eq. (7) [(J/kg)^(-2m)]."""
    return (np.asarray(r_dust, dtype=np.float64) / np.asarray(c_b, dtype=np.float64) ** 2) ** np.asarray(m, dtype=np.float64)


def dust_fraction_from_energy(w, c_b, r_dust, m):
    """Eq. (7): P = C W^(2m), C = (R_dust / C_B^2)^m, clipped to [0, 1].

    w: specific fracture energy [J/kg]; equals eq. (6) with R_max from eq. (4).
    """
    w = np.asarray(w, dtype=np.float64)
    return np.minimum(dust_coefficient(r_dust, c_b, m) * w ** (2.0 * np.asarray(m, dtype=np.float64)), 1.0)


def stokes_settling_velocity(radius, density, air_density=1.2, air_viscosity=1.8e-5, g=9.81):
    """Terminal settling speed [m/s] of a sphere of radius [m] and density [kg/m^3] in air (Stokes)."""
    return 2.0 / 9.0 * (np.asarray(density) - air_density) * g * np.asarray(radius) ** 2 / air_viscosity
