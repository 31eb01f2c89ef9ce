"""EDEM core (Sect. 3.1, 4.1): bonded spheres with rotation, pore-spring breakage and the
fracture energy of eqs. (3)-(4), as numba kernels over arrays and scalars.

Module map (where each law and mechanism lives)
-----------------------------------------------
=================  ========================================================================
sim.py             ``EdemSim``, the public API: building a scene, spawning rigid bodies,
                   ``advance_frame``; the time-step limit; the frame's events
state.py           ``EdemState``: the struct-of-arrays state (elements, springs, bodies)
laws.py            the scalar laws, one home each: the pore spring with its co-rotation
                   (``spring_row1``) and its gather on an element (``gather_rows1``), the
                   contact law (``_contact_general``, normal spring and dashpot,
                   tangential dashpot), the fracture radius of eq. (4)
                   (``fracture_radius``, the @njit twin of ``core.laws.bond_r_max``), the
                   integration step (``_integrate1``, ``_qintegrate``)
intrinsics.py      all the LLVM IR: the 4-lane vector twins of those laws
                   (``_spring_rows4``, ``_gather_rows``, ``_integrate4``; bit for bit
                   the scalar laws), the atomics and the prefetch
contacts.py        contacts with large (rigid) bodies and with static polygons
neighbours.py      the uniform grid and the candidate (Verlet) lists
springs.py         the pore springs' tables for the passes (constants, int32 codes, rows)
scheduler.py       the load balance of the parallel passes (chunks claimed at run time)
passes.py          the passes of a substep: ``spring_pass``, ``element_pass``,
                   ``fused_pass`` (the two in one sweep), ``large_pass``
driver.py          ``run_substeps``: the substep loop, the candidate-list updates, the
                   events (the per-frame driver EdemSim calls)
activity.py        sleeping elements: when an element falls asleep, what wakes it, the
                   live counts the passes skip chunks by (docs/sleeping.md)
materials.py       the columns of the material table ``mat``
bundles.py         the named tuples the passes and the driver take their arrays in
kernels.py         all of the above in one namespace (``K.name``)
numba_setup.py     the threading layer, and the kernel cache stamped with the hash of all
                   the kernel sources (an edit anywhere recompiles every kernel)
=================  ========================================================================

Precision: everything is float64. The pore-spring model subtracts a rest offset of
~3.4e-2 m from a current offset to get stretches of 1e-5..1e-3 m, then squares them for
the fracture energy W_I (eq. 3): in float32 a 1e-5 m stretch keeps only ~3 significant
digits, and settled objects drift by the rounding of x += v dt at 1e-5 m moves.

Determinism: every kernel that runs in parallel writes only its own index (or its own
candidate row, or its spring's row). Forces are gathered: each element sums, in a fixed
order, gravity, contacts with elements of its own object (its candidate row: the 27 grid
cells in a fixed order, elements of a cell in index order, then the pairs that serial
updates appended, in the order they were made), its pore springs (CSR order), contacts
with other objects (same loop), large bodies (index order) and floor polygons (index
order). A spring's force is computed once per spring, written to the spring's row and
read by both ends, with opposite signs. Integer reductions only. So a run is
bit-identical for any thread count.

Design notes and the paper's open points: docs/paper_notes.md.
"""

from . import numba_setup  # noqa: F401  (first: the threading layer and the kernel cache stamp)
