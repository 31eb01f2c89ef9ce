"""Named material presets for EDEM objects.

Every value is a parameter (see ``params.MaterialParams`` for units) and a scene may
override any of them per object (``<object>.material_overrides.<field>``).

How the values were chosen
--------------------------
The paper gives no constants. Real stiffnesses (concrete E ~ 30 GPa gives a bond
stiffness k ~ E r ~ 5e8 N/m for r = 0.017 m) would need dt ~ 1e-6 s; the paper runs
2048 elements at interactive rates, so its springs are far softer. We keep the
*order* between materials physical and soften the absolute stiffness as far as the
paper's wall allows: the 1.0 m x 0.08 m wall (two to three element layers, r = 0.017 m,
element mass ~0.09 kg) buckled under its own weight at k_p = 1e5 N/m and stands with
k_p = 3.5e5 N/m, which the stability check of ``edem.sim`` allows up to dt ~5.7e-5 s
(the scenes use dt = 1/30000 s).

- k_p, k_cn: 3.5e5 N/m for concrete, scaled by sqrt(E / 30 GPa) for the others
  (concrete 30 GPa, brick 15 GPa, granite 50 GPa, soda-lime glass 70 GPa, steel 200 GPa;
  handbook values). sqrt, not linear, keeps every preset stable at the same dt.
- break_strain: pore spring breaks at |dx| > break_strain * rest length. Set from the
  tensile failure strain scaled by the same softening (a settled wall under gravity
  compresses its bottom springs by ~0.5 %, so thresholds sit well above that): concrete
  3 %, brick 2.5 %, granite 3.5 %, glass 1.2 % (brittle: lowest failure strain).
- break_angle: relative rotation at which a bond fails, rad; glass smallest.
- eta_*: small dashpots (damping ratio ~0.05-0.1 of the element-pair oscillator): larger
  pore dashpots acting on the rotation-coupled stretch rate made the explicit step
  unstable long before the spring did (measured), and impacts must still propagate.
- density: handbook values (concrete 2400, brick 1900, granite 2700, glass 2500, steel
  7850 kg/m^3).
- work_index (Bond, kWh per short ton): granite 14.4 (Bond's tables, via docs/paper_notes.md);
  concrete 12.0 and brick 11.0 (the notes: "roughly 10-15, no firm source": we take the
  middle, brick a little softer); glass 12.3 (Bond's tables list glass ~12.3; quoted in
  comminution handbooks). C_B = 39.7 W_i J kg^-1 m^0.5 (docs/paper_notes.md), times c_b_scale.
  With physical C_B an element of r = 0.017 m shatters only above ~4 kJ/kg, which the
  softened springs (break energy ~0.1 J per spring) never store: scenes that want
  element fracture scale C_B down and say so in their description.
- gs_modulus (Gaudin-Schuhmann m <= 1): 0.7 for concrete/brick/granite, 0.9 for glass
  (brittle materials give a flatter, finer distribution; typical crushing data 0.6-1.0).
- r_dust: 1e-6 m, the paper's R_dust.
- steel: for rigid impactors (no pore springs; only contact values and density matter).
"""

from __future__ import annotations

import difflib

BOND_SI_FACTOR = 39.7  # J kg^-1 m^0.5 per (kWh / short ton): W [J/kg] = 39.7 W_i / sqrt(R [m])

_BASE_K = 3.5e5  # N/m, concrete pore spring (see module docstring)


def _k(young_gpa: float) -> float:
    return _BASE_K * (young_gpa / 30.0) ** 0.5


PRESETS: dict[str, dict] = {
    "concrete": dict(
        density=2400.0, k_cn=_k(30), eta_cn=15.0, eta_ct=5.0, k_p=_k(30), eta_p=15.0,
        break_strain=0.03, break_angle=0.25, work_index=12.0, c_b_scale=1.0, gs_modulus=0.7, r_dust=1.0e-6,
        source="E 30 GPa, density 2400; W_i 12 (paper notes: 10-15); see materials.py docstring"),
    "brick": dict(
        density=1900.0, k_cn=_k(15), eta_cn=12.0, eta_ct=4.0, k_p=_k(15), eta_p=12.0,
        break_strain=0.025, break_angle=0.22, work_index=11.0, c_b_scale=1.0, gs_modulus=0.7, r_dust=1.0e-6,
        source="E 15 GPa, density 1900; W_i 11 (paper notes: 10-15); see materials.py docstring"),
    "granite": dict(
        density=2700.0, k_cn=_k(50), eta_cn=18.0, eta_ct=6.0, k_p=_k(50), eta_p=18.0,
        break_strain=0.035, break_angle=0.3, work_index=14.4, c_b_scale=1.0, gs_modulus=0.7, r_dust=1.0e-6,
        source="E 50 GPa, density 2700; Bond W_i 14.4 kWh/short ton"),
    "glass": dict(
        density=2500.0, k_cn=_k(70), eta_cn=12.0, eta_ct=4.0, k_p=_k(70), eta_p=12.0,
        break_strain=0.012, break_angle=0.1, work_index=12.3, c_b_scale=1.0, gs_modulus=0.9, r_dust=1.0e-6,
        source="soda-lime glass E 70 GPa, density 2500; brittle: low failure strain; W_i ~12.3"),
    "steel": dict(
        density=7850.0, k_cn=_k(200), eta_cn=10.0, eta_ct=5.0, k_p=_k(200), eta_p=10.0,
        break_strain=0.05, break_angle=0.5, work_index=20.0, c_b_scale=1.0, gs_modulus=0.7, r_dust=1.0e-6,
        source="rigid impactors: density 7850; contact values only (harmonic mean with the target)"),
}


def material_names() -> list[str]:
    return sorted(PRESETS)


def preset(name: str) -> dict:
    """A copy of the preset's values; unknown names raise KeyError naming the closest."""
    if name not in PRESETS:
        close = difflib.get_close_matches(name, PRESETS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown material {name!r}{hint} (known: {', '.join(material_names())})")
    return dict(PRESETS[name])
