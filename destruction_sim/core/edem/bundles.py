"""The named tuples the EDEM passes and the driver take their arrays in, so that no
kernel needs dozens of positional parameters (and numba can still inline the calls: it
compiles a call of more than 30 arguments with *args). Each field is the array of the
same name in EdemState / EdemScratch (see there for shapes, dtypes and units). A kernel
unpacks a bundle at its top: the arrays are the same, only their passing is grouped."""

from __future__ import annotations

from collections import namedtuple

#: the element state the passes read, and what they need of each element
#: (awake: activity.py's flags, 1 for every element with sleeping off; wake: requests the passes write)
Elements = namedtuple("Elements", "pos vel quat omega radius mass inertia obj active small edem awake wake")
#: kinematic EDEM bodies: flag per element, body row, centre in the body, body poses at the end of the substep
Kinematics = namedtuple("Kinematics", "kinematic kin_body kin_local kin_next")
#: the element pass's side of the pore springs (sp_broke, sp_other: the pairs of springs
#: broken in this substep, for fused_pass's pending rows)
SpringSide = namedtuple("SpringSide", "sp_ptr sp_code sp_row sp_broke sp_other")
#: the spring pass's inputs (springs.spring_constants) and outputs
SpringRows = namedtuple("SpringRows", "ends geom obj_const intact sp_row stretch angle broke")
#: large (rigid) bodies
Bodies = namedtuple("Bodies", "large_idx large_kind large_half large_inertia")
#: static convex polygons
Polygons = namedtuple("Polygons", "poly_n poly_d poly_ptr poly_verts poly_mat")
#: the element pass's outputs
ElementOut = namedtuple("ElementOut", "pos_o vel_o quat_o omega_o pos_ref disp2 w_out frac")
#: candidate rows: counts per row, the row width, the rows
Candidates = namedtuple("Candidates", "counts stride nbr_idx")
#: the uniform grid (neighbours.grid_params / grid_build)
Grid = namedtuple("Grid", "lo h dims cell_start cell_elems")
#: the pore springs as the neighbour search sees them: per element (CSR) its springs and their other ends
Bonds = namedtuple("Bonds", "sp_ptr sp_other sp_idx intact")
#: the loads of a substep: dt (s), gravity (m/s^2), linear damping (1/s), applied force per element (N), materials
Loads = namedtuple("Loads", "dt gx gy gz lin_damp ext_force mat")

#: run_substeps's bundles: the driver's settings
DriverOptions = namedtuple("DriverOptions", "max_cells_factor h_min rmax_small skin verify_lists nth")
#: the element state with the kinematic bodies and the double buffer
DriverState = namedtuple("DriverState", "pos vel quat omega pos_o vel_o quat_o omega_o radius mass inertia obj "
                                        "active small edem kinematic kin_body kin_local kin_pose")
#: the springs with their tables (springs.spring_constants, spring_codes, passes.fuse_plan) and scratch
DriverSprings = namedtuple("DriverSprings", "pairs intact sp_ptr sp_idx sp_sign sp_other sp_geom sp_ends obj_const "
                                            "sp_code fz_lo fz_rng sp_row sp_stretch sp_angle sp_broke")
#: the candidate lists and grid kept from call to call, and the scratch of their builds
DriverLists = namedtuple("DriverLists", "lists_i lists_f counts nbr_idx pos_ref disp2 use intact_ref cell_start "
                                        "cell_elems elem_cell marks")
#: sleeping (activity.py): settle (substeps quiet before sleeping; 0: sleeping off), the flags and requests, quiet time, sleep speed, the
#: boundary springs (list, membership, stretch when entered), live counts per element and spring
#: chunk, the elements flagged 2, counters, and per element chunk the bounding box of a fully asleep one (lo, hi) and
#: whether it is kept
Activity = namedtuple("Activity", "settle awake wake quiet v_sleep bnd bnd_in bnd_ref el_live sp_live just stats "
                                  "ch_box ch_ok")
#: what activity.py reads of the springs
ActSprings = namedtuple("ActSprings", "ends intact sp_ptr sp_idx sp_other obj mat sp_row")
#: the growable event buffers: spring breaks (int, real), element fractures (int, real), fracture scratch
DriverEvents = namedtuple("DriverEvents", "ev_b_int ev_b_real ev_f_int ev_f_real w_buf frac_buf")
