"""Every EDEM kernel, law and table constant in one namespace (``from .edem import kernels
as K``; ``K.spring_pass``, ``K.K_P`` ...), for EdemSim, the scene builder, the packing
and the tests. Nothing is defined here: each name comes from its home module (the module
map is in the package docstring, ``destruction_sim/core/edem/__init__.py``)."""

from __future__ import annotations

from . import activity, bundles, contacts, driver, intrinsics, laws, materials, neighbours, passes, scheduler, springs

_HOMES = (materials, bundles, intrinsics, laws, contacts, neighbours, springs, scheduler, passes, driver, activity)


def _export(mods):
    names = {}
    for m in mods:
        for k, v in vars(m).items():
            if k.startswith("__") or k in ("annotations", "np", "njit", "prange", "ir", "types", "cgutils",
                                             "intrinsic", "numba", "os", "namedtuple"):
                continue
            if isinstance(v, type(materials)):
                continue
            names.setdefault(k, v)
    return names


globals().update(_export(_HOMES))
