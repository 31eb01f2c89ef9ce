"""Numba kernels of the EDEM core. Module-level functions over arrays and scalars only.

Precision: everything is float64. The pore-spring model subtracts a rest offset of
~3.4e-2 m from a current offset to get stretches of 1e-5..1e-3 m, then squares them
for the fracture energy W_I (eq. 3): in float32 (6e-8 m resolution on a 1 m scene,
~1e-8 m on a 3.4e-2 m offset) a 1e-5 m stretch keeps only ~3 significant digits and
W_I ~6, and settled objects drift by the rounding of x += v dt at 1e-5 m moves.
float64 costs 2x the memory traffic, which at these sizes (<= 1M elements, ~0.5 kB per
element in all) is affordable: the benchmark meets its targets in float64.

Determinism: every kernel that runs in parallel writes only its own index (or its own
candidate row, or its spring's row). Forces are gathered: each element sums, in a fixed
order, gravity, contacts with elements of its own object (its candidate row: the 27 grid
cells in a fixed order, elements of a cell in index order, then the pairs that serial
updates appended, in the order they were made), its pore springs (CSR order), contacts
with other objects (same loop), large bodies (index order) and floor polygons (index
order). A spring's force is computed once per spring, written to the spring's row and
read by both ends, with opposite signs. Integer reductions only. So a run is
bit-identical for any thread count.

Per substep (run_substeps): spring_pass (forces, energies, breaks) -> record and apply
the breaks -> candidate-list update (local_refresh or nbr_build) -> element_pass
(forces, fracture test, integration; again without the test if elements fractured)
-> large_pass. Cost on the 2048-element wall_ball (impact included), 1 thread, AMD EPYC VM,
~270-290 us per substep: spring_pass ~47 %, element_pass ~45 %, candidate-list updates
~4.5 %, large_pass ~2.5 %, recording the breaks ~1 % (rdtsc timers around each part). The
spring pass, the element pass's gather of the spring rows and its integration step are
4-wide vector code (LLVM IR intrinsics, below); before them a substep cost ~330-350 us. On 2 threads the
spring and element passes share their work in chunks claimed at run time ("load
balance", below): the same wall_ball substep 198 -> 169 us against numba's static halves.
From FUSE_MIN_ELEMENTS elements (EdemSim), a substep whose candidate rows need no update
runs fused_pass instead of spring_pass -> breaks -> element_pass: the spring part and the
element part chunk after chunk, the same results bit for bit, with the spring rows and
the state read back from cache (whole runs of the standing slab, 1 thread: 131k elements
0.76, 1M 0.86 of the two passes).

Conventions: quaternions (x, y, z, w), rotating body axes to world axes; angular
velocities in world axes (rad/s).

Material table ``mat`` (n_objects, N_MAT) float64, columns below.
"""

from __future__ import annotations

import os

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

# Threading layer: on the 2-core development VM, TBB made a 2-thread prange 6x *slower*
# than one thread (200k-element loop: 230 us vs 36 us) while OpenMP gave the expected 2x
# (19 us). Prefer OpenMP unless the user chose a layer (NUMBA_THREADING_LAYER); this is
# process-wide and only takes effect if no parallel kernel has run yet.
if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

# material table columns
K_CN = 0        # normal contact spring, N/m
ETA_CN = 1      # normal contact dashpot, N s/m
ETA_CT = 2      # tangential contact dashpot, N s/m
K_P = 3         # pore spring, N/m
ETA_P = 4       # pore spring dashpot, N s/m
BREAK_STRAIN = 5  # pore spring breaks when |dx| > BREAK_STRAIN * rest length
BREAK_ANGLE = 6   # pore spring breaks when relative rotation > BREAK_ANGLE, rad
C_B = 7         # Bond coefficient used in eq. (4), J kg^-1 m^0.5 (per-mass W_I)
R_DUST = 8      # smallest debris size, m
GS_M = 9        # Gaudin-Schuhmann distribution modulus m (1)
COS_HALF_BREAK = 10  # cos(BREAK_ANGLE / 2): rotation test without arccos
N_MAT = 11

# local_refresh (candidate lists): when an element has moved more than skin/2, every
# element that has moved more than REFRESH_FRACTION * skin/2 gets a new row, so the
# elements about to cross do not each need a refresh of their own a step later
# (wall_ball, 1 thread, the refresh's share of a substep: 1.0 -> 27.5 us, 0.6 -> 11.3 us,
# 0.4 -> 12.8 us, 0.25 -> 15.3 us). Any fraction in (0, 1] is correct.
REFRESH_FRACTION = 0.6

# large body kinds
LARGE_SPHERE = 0
LARGE_BOX = 1

# element_pass: software prefetch of the candidate row of the element this many elements
# ahead. Only ~1/4 of the elements of a standing wall have a candidate (counts > 0), so
# the rows (17 slots = 136 bytes apart) are read sparsely and the hardware prefetcher
# does not fetch them; from 131k elements on, where they no longer fit a cache, every
# row read waited for memory. Element pass alone, 1 thread, AMD EPYC VM: 131k elements
# 91-94 -> 73-75 ns/element (16 ahead: 73; prefetching only rows with a candidate: the
# same), 2048 elements 55 -> 54.
CANDIDATE_PREFETCH_AHEAD = 8

# spring_codes: the largest int32 code 2 s + end; the element pass's index holds 2**30 springs
MAX_SPRING_CODE = 2 ** 31 - 1

# ------------------------------------------------------------------ small vector helpers
@intrinsic
def _prefetch(typingctx, arr, idx):
    """Hint (llvm.prefetch: read, high locality, data cache) that element ``idx`` of the
    1-D array ``arr`` will be read soon. No effect on results; never faults."""
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        k = context.cast(builder, args[1], signature.args[1], types.intp)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(builder.gep(ary.data, [k]), i8p), ir.Constant(i32, 0), ir.Constant(i32, 3),
                          ir.Constant(i32, 1)])
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def _fetch_add(typingctx, arr, idx, val):
    """Atomically add ``val`` to element ``idx`` of the 1-D int64 array ``arr`` and return
    the value it had (llvm atomicrmw add, monotonic: a counter, no other memory ordered)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64 and arr.ndim == 1):
        return None
    sig = types.int64(arr, idx, val)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        k = context.cast(builder, args[1], signature.args[1], types.intp)
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", builder.gep(ary.data, [k]), v, "monotonic")
    return sig, codegen


@intrinsic
def _load_acquire(typingctx, arr, idx):
    """Element ``idx`` of the 1-D int64 array ``arr``, read atomically with acquire
    ordering: what the thread that stored it with _store_release wrote before is visible
    after it (fused_pass's hand-over of spring rows from thread to thread)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64 and arr.ndim == 1):
        return None
    sig = types.int64(arr, idx)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        k = context.cast(builder, args[1], signature.args[1], types.intp)
        return builder.load_atomic(builder.gep(ary.data, [k]), "acquire", 8)
    return sig, codegen


@intrinsic
def _store_release(typingctx, arr, idx, val):
    """Store ``val`` into element ``idx`` of the 1-D int64 array ``arr`` atomically with
    release ordering (see _load_acquire)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64 and arr.ndim == 1):
        return None
    sig = types.void(arr, idx, val)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        k = context.cast(builder, args[1], signature.args[1], types.intp)
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(v, builder.gep(ary.data, [k]), "release", 8)
        return context.get_dummy_value()
    return sig, codegen


# ------------------------------------------------------------------ 4-wide vector intrinsics
# LLVM IR written through numba.extending.intrinsic, for the loops that numba's scalar
# code left slow (the spring rows, their gather, the integration step): LLVM does not
# vectorise them itself (numba leaves LLVM's SLP vectoriser off, after miscompilations,
# and the loop vectoriser cannot handle the indexed loads or the branches).
# <4 x double> maps to one AVX register (two SSE registers without AVX). They are defined
# here and not in a module of their own because numba's on-disk cache of a kernel is
# keyed on the kernel's own source file only: an edit elsewhere would leave stale kernels.
_D = ir.DoubleType()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V4 = ir.VectorType(_D, 4)
_V4I = ir.VectorType(_I64, 4)
_M4 = ir.VectorType(ir.IntType(1), 4)


def _c32(k):
    return ir.Constant(_I32, k)


def _c64(k):
    return ir.Constant(_I64, k)


def _shuffle(b, x, y, idx):
    return b.shuffle_vector(x, y, ir.Constant(ir.VectorType(_I32, 4), idx))


def _transpose4(b, rows, ncols):
    """Rows rows[0..3] (<4 x double> each) -> their first ncols columns, each a
    <4 x double> over the four rows (unpack low/high, then swap 128-bit halves)."""
    t0 = _shuffle(b, rows[0], rows[1], [0, 4, 2, 6])
    t1 = _shuffle(b, rows[0], rows[1], [1, 5, 3, 7])
    t2 = _shuffle(b, rows[2], rows[3], [0, 4, 2, 6])
    t3 = _shuffle(b, rows[2], rows[3], [1, 5, 3, 7])
    cols = (_shuffle(b, t0, t2, [0, 1, 4, 5]), _shuffle(b, t1, t3, [0, 1, 4, 5]),
            _shuffle(b, t0, t2, [2, 3, 6, 7]), _shuffle(b, t1, t3, [2, 3, 6, 7]))
    return cols[:ncols]


def _vfma(b, x, y, z):
    """x * y + z, rounded once (llvm.fma)."""
    fn = cgutils.get_or_insert_function(b.module, ir.FunctionType(_V4, [_V4, _V4, _V4]), "llvm.fma.v4f64")
    return b.call(fn, [x, y, z])


def _vcross(b, ax, ay, az, bx, by, bz):
    """a x b over four lanes, each component a_i b_j - a_j b_i with the first product
    fused: the rounding spring_pass's scalar code had (fastmath 'contract'), so the
    spring rows stayed bit-identical."""
    return (_vfma(b, ay, bz, b.fneg(b.fmul(az, by))), _vfma(b, az, bx, b.fneg(b.fmul(ax, bz))),
            _vfma(b, ax, by, b.fneg(b.fmul(ay, bx))))


def _row_ptr(b, ary, k):
    """<4 x double>* to row k of a C-contiguous 2-D float64 array (its runtime row stride)."""
    st = cgutils.unpack_tuple(b, ary.strides)[0]
    p = b.gep(b.bitcast(ary.data, ir.IntType(8).as_pointer()), [b.mul(k, st)])
    return b.bitcast(p, _V4.as_pointer())


def _load_row(b, ary, k, width):
    """Row k of a C 2-D float64 array as <4 x double>: width 4 reads 4 doubles; width 3
    reads 3 (llvm.masked.load: never past the row, so never past the array) and lane 3 is 0."""
    p = _row_ptr(b, ary, k)
    if width == 4:
        return b.load(p, align=8)
    fn = cgutils.get_or_insert_function(b.module, ir.FunctionType(_V4, [_V4.as_pointer(), _I32, _M4, _V4]),
                                        "llvm.masked.load.v4f64.p0")
    return b.call(fn, [p, _c32(8), ir.Constant(_M4, [1, 1, 1, 0]), ir.Constant(_V4, [0.0] * 4)])


def _is_c_array(t, ndim, dtype):
    return isinstance(t, types.Array) and t.ndim == ndim and t.layout == "C" and t.dtype == dtype


@intrinsic
def _gather_rows(typingctx, sp_row, sp_code, q0, q1, fx, fy, fz, tx, ty, tz):
    """The element pass's sum over its CSR slots q0 <= q < q1 of the spring rows
    (spring_pass): s = sp_code[q] >> 1, force columns 0-2 negated when sp_code[q] & 1
    (end b), energy column 3, torque columns 4-6, added in slot order onto the running
    force (fx, fy, fz) and torque (tx, ty, tz), the energy onto 0. Returns (fx, fy, fz,
    W, tx, ty, tz). Two <4 x double> accumulators (columns 0-3 and 4-7, the sign as an
    XOR of the sign bit, exactly a product with -1.0): the same additions in the same
    order as the scalar loop it replaced, so bit for bit the same sums; column 7 is
    read and dropped. sp_row: C (S, >= 8) float64; sp_code: C int32."""
    if not (_is_c_array(sp_row, 2, types.float64) and _is_c_array(sp_code, 1, types.int32)):
        return None
    f64 = types.float64
    sig = types.UniTuple(f64, 7)(sp_row, sp_code, q0, q1, f64, f64, f64, f64, f64, f64)

    def codegen(context, builder, signature, args):
        b = builder
        row = context.make_array(signature.args[0])(context, b, args[0])
        code = context.make_array(signature.args[1])(context, b, args[1])
        lo = context.cast(b, args[2], signature.args[2], types.intp)
        hi = context.cast(b, args[3], signature.args[3], types.intp)
        zero = ir.Constant(_V4, [0.0] * 4)
        acc0 = cgutils.alloca_once(b, _V4)
        acc1 = cgutils.alloca_once(b, _V4)
        a0, a1 = zero, zero
        for k in range(3):
            a0 = b.insert_element(a0, args[4 + k], _c32(k))
            a1 = b.insert_element(a1, args[7 + k], _c32(k))
        b.store(a0, acc0)
        b.store(a1, acc1)
        force_lanes = ir.Constant(_V4I, [-1, -1, -1, 0])
        with cgutils.for_range_slice(b, lo, hi, ir.Constant(lo.type, 1), inc=True) as (q, _):
            c = b.zext(b.load(b.gep(code.data, [q])), _I64)
            sign = b.shl(b.and_(c, _c64(1)), _c64(63))
            sv = b.insert_element(ir.Constant(_V4I, ir.Undefined), sign, _c32(0))
            sv = b.and_(_shuffle(b, sv, ir.Constant(_V4I, ir.Undefined), [0, 0, 0, 0]), force_lanes)
            p = _row_ptr(b, row, b.lshr(c, _c64(1)))
            r0 = b.bitcast(b.xor(b.bitcast(b.load(p, align=8), _V4I), sv), _V4)
            r1 = b.load(b.gep(p, [_c64(1)]), align=8)
            b.store(b.fadd(b.load(acc0), r0), acc0)
            b.store(b.fadd(b.load(acc1), r1), acc1)
        a0 = b.load(acc0)
        a1 = b.load(acc1)
        out = [b.extract_element(a0, _c32(k)) for k in range(4)] + [b.extract_element(a1, _c32(k)) for k in range(3)]
        return context.make_tuple(b, signature.return_type, out)
    return sig, codegen


@intrinsic
def _spring_rows4(typingctx, pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, s0, nv):
    """Springs s0 .. s0 + nv - 1 (nv in 1..4), one per lane: spring_pass's formula (see
    there) and its row, written for each of the nv springs: columns 0-2 the force on end
    a, 3 the energy, 4-6 the torque, 7 zero; all 0 for a spring not intact, force and
    torque 0 for one that breaks. Returns (break mask: bit k set when spring s0 + k is
    intact and |dx|^2 > geom[s, 3] or the aligned q_a . q_b < obj_const[o, 2], o = obj[a]),
    (|dx|^2 per lane), (q_a . q_b, sign-aligned, per lane)). Each element row is read
    once per lane and the four rows transposed to one vector per component, so the
    ~80 floating-point operations of a spring serve four springs. Lanes past nv repeat
    spring s0 + nv - 1 and store nothing. Every product and sum is rounded as in the
    scalar code it replaced. Arrays (spring_constants): C-contiguous, float64 pos, vel,
    omega (n, >= 3), quat (n, >= 4), geom (S, >= 4), obj_const (n_objects, >= 3), sp_row
    (S, >= 8); int32 ends (S, 2) and obj (n,); intact uint8 (S,)."""
    for arr in (pos, vel, quat, omega, geom, obj_const, sp_row):
        if not _is_c_array(arr, 2, types.float64):
            return None
    if not (_is_c_array(ends, 2, types.int32) and _is_c_array(obj, 1, types.int32)
            and _is_c_array(intact, 1, types.uint8)):
        return None
    f64 = types.float64
    sig = types.Tuple((types.int64, types.UniTuple(f64, 4), types.UniTuple(f64, 4)))(
        pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, s0, nv)

    def codegen(context, builder, signature, args):
        b = builder
        apos, avel, aquat, aom, aends, ageom, aobj, aconst, aintact, arow = (
            context.make_array(signature.args[k])(context, b, args[k]) for k in range(10))
        first = context.cast(b, args[10], signature.args[10], types.intp)
        nvalid = context.cast(b, args[11], signature.args[11], types.intp)
        last = b.sub(nvalid, _c64(1))
        sp = [b.add(first, b.select(b.icmp_signed("<", _c64(k), nvalid), _c64(k), last)) for k in range(4)]
        pp = aends.data
        ia = [b.sext(b.load(b.gep(pp, [b.shl(s, _c64(1))])), _I64) for s in sp]
        ib = [b.sext(b.load(b.gep(pp, [b.add(b.shl(s, _c64(1)), _c64(1))])), _I64) for s in sp]
        oa = [b.sext(b.load(b.gep(aobj.data, [i])), _I64) for i in ia]

        def gather(ary, idx, width, ncols):
            return _transpose4(b, [_load_row(b, ary, k, width) for k in idx], ncols)

        zero = ir.Constant(_V4, [0.0] * 4)
        half = ir.Constant(_V4, [0.5] * 4)
        # orientation: q_b sign-aligned with q_a, mean frame q_m = q_a + q_b (unnormalised)
        qax, qay, qaz, qaw = gather(aquat, ia, 4, 4)
        qbx, qby, qbz, qbw = gather(aquat, ib, 4, 4)
        dot = _vfma(b, qaw, qbw, _vfma(b, qaz, qbz, _vfma(b, qax, qbx, b.fmul(qay, qby))))
        neg = b.fcmp_ordered("<", dot, zero)
        qbx, qby, qbz, qbw = (b.select(neg, b.fneg(v), v) for v in (qbx, qby, qbz, qbw))
        dot = b.select(neg, b.fneg(dot), dot)
        mx, my, mz, mw = b.fadd(qax, qbx), b.fadd(qay, qby), b.fadd(qaz, qbz), b.fadd(qaw, qbw)
        c = b.fdiv(ir.Constant(_V4, [2.0] * 4), _vfma(b, mw, mw, _vfma(b, mz, mz, _vfma(b, mx, mx, b.fmul(my, my)))))
        # rest offset in the mean frame: v + c (w p + u x p), p = u x v, c = 2 / |q_m|^2;
        # c applied last, so the cross products do not wait for the division
        vx, vy, vz, lim2 = gather(ageom, sp, 4, 4)
        px, py, pz = _vcross(b, mx, my, mz, vx, vy, vz)
        cx, cy, cz = _vcross(b, mx, my, mz, px, py, pz)
        r0x = _vfma(b, c, _vfma(b, mw, px, cx), vx)
        r0y = _vfma(b, c, _vfma(b, mw, py, cy), vy)
        r0z = _vfma(b, c, _vfma(b, mw, pz, cz), vz)
        # stretch and energy
        xax, xay, xaz = gather(apos, ia, 3, 3)
        xbx, xby, xbz = gather(apos, ib, 3, 3)
        lx, ly, lz = b.fsub(xbx, xax), b.fsub(xby, xay), b.fsub(xbz, xaz)
        dx, dy, dz = b.fsub(lx, r0x), b.fsub(ly, r0y), b.fsub(lz, r0z)
        d2 = _vfma(b, dz, dz, _vfma(b, dx, dx, b.fmul(dy, dy)))
        kp, ep, cos_half = gather(aconst, oa, 4, 3)
        e = b.fmul(b.fmul(half, kp), d2)
        # dashpot on the relative velocity less the mean spin, force and midpoint torque
        wax, way, waz = gather(aom, ia, 3, 3)
        wbx, wby, wbz = gather(aom, ib, 3, 3)
        rx, ry, rz = _vcross(b, b.fmul(half, b.fadd(wax, wbx)), b.fmul(half, b.fadd(way, wby)),
                             b.fmul(half, b.fadd(waz, wbz)), lx, ly, lz)
        vax, vay, vaz = gather(avel, ia, 3, 3)
        vbx, vby, vbz = gather(avel, ib, 3, 3)
        fx = _vfma(b, kp, dx, b.fmul(ep, b.fsub(b.fsub(vbx, vax), rx)))
        fy = _vfma(b, kp, dy, b.fmul(ep, b.fsub(b.fsub(vby, vay), ry)))
        fz = _vfma(b, kp, dz, b.fmul(ep, b.fsub(b.fsub(vbz, vaz), rz)))
        tx, ty, tz = _vcross(b, b.fmul(half, lx), b.fmul(half, ly), b.fmul(half, lz), fx, fy, fz)
        # which lanes are intact, which break
        itv = ir.Constant(_V4, ir.Undefined)
        for k in range(4):
            itv = b.insert_element(itv, b.uitofp(b.load(b.gep(aintact.data, [sp[k]])), _D), _c32(k))
        ok = b.fcmp_ordered("!=", itv, zero)
        brk = b.and_(ok, b.or_(b.fcmp_ordered(">", d2, lim2), b.fcmp_ordered("<", dot, cos_half)))
        live = b.and_(ok, b.not_(brk))
        fx, fy, fz, tx, ty, tz = (b.select(live, v, zero) for v in (fx, fy, fz, tx, ty, tz))
        out0 = _transpose4(b, [fx, fy, fz, b.select(ok, e, zero)], 4)
        out1 = _transpose4(b, [tx, ty, tz, zero], 4)
        for k in range(4):
            with b.if_then(b.icmp_signed("<", _c64(k), nvalid), likely=True):
                rp = _row_ptr(b, arow, sp[k])
                b.store(out0[k], rp, align=8)
                b.store(out1[k], b.gep(rp, [_c64(1)]), align=8)
        mask = b.zext(b.bitcast(brk, ir.IntType(4)), _I64)
        t4 = signature.return_type.types[1]
        return context.make_tuple(b, signature.return_type, [
            mask, context.make_tuple(b, t4, [b.extract_element(d2, _c32(k)) for k in range(4)]),
            context.make_tuple(b, t4, [b.extract_element(dot, _c32(k)) for k in range(4)])])
    return sig, codegen


def _vec_constant(x):
    return ir.Constant(_V4, [float(x)] * 4)


def _shuffle8(b, x, y, idx):
    """4 lanes picked from the 8 of x ++ y (both <4 x double>)."""
    return b.shuffle_vector(x, y, ir.Constant(ir.VectorType(_I32, len(idx)), idx))


def _deinterleave3(b, v0, v1, v2):
    """Three <4 x double> holding four consecutive rows of a C (n, 3) array
    [a0 b0 c0 a1] [b1 c1 a2 b2] [c2 a3 b3 c3] -> the columns a, b, c over the four rows."""
    v01 = _shuffle8(b, v0, v1, list(range(8)))
    v2w = _shuffle8(b, v2, v2, list(range(8)))
    return tuple(b.shuffle_vector(v01, v2w, ir.Constant(ir.VectorType(_I32, 4), [k, k + 3, k + 6, k + 9]))
                 for k in range(3))


def _interleave3(b, a, c1, c2):
    """Columns a, c1, c2 (<4 x double> over four rows) -> the three vectors of the rows'
    C (n, 3) layout (inverse of _deinterleave3)."""
    ab = _shuffle8(b, a, c1, list(range(8)))
    cc = _shuffle8(b, c2, c2, list(range(8)))
    return tuple(b.shuffle_vector(ab, cc, ir.Constant(ir.VectorType(_I32, 4), idx))
                 for idx in ([0, 4, 8, 1], [5, 9, 2, 6], [10, 3, 7, 11]))


def _rows3_ptr(b, ary, i):
    """double* to element [i, 0] of a C (n, 3) float64 array."""
    return b.bitcast(_row_ptr(b, ary, i), _D.as_pointer())


def _load_rows3(b, ary, i):
    """Rows i .. i + 3 of a C (n, 3) float64 array as their three columns."""
    p = _rows3_ptr(b, ary, i)
    v = [b.load(b.bitcast(b.gep(p, [_c64(4 * k)]), _V4.as_pointer()), align=8) for k in range(3)]
    return _deinterleave3(b, *v)


def _masked_store(b, val, ptr, mask):
    """Store the lanes of val set in mask (<4 x i1>) at ptr: a plain vector store when all
    four are set (the common case; AMD's masked store is several times slower)."""
    all_set = b.icmp_unsigned("==", b.bitcast(mask, ir.IntType(4)), ir.Constant(ir.IntType(4), 15))
    with b.if_else(all_set, likely=True) as (full, part):
        with full:
            b.store(val, ptr, align=8)
        with part:
            fn = cgutils.get_or_insert_function(
                b.module, ir.FunctionType(ir.VoidType(), [_V4, _V4.as_pointer(), _I32, _M4]),
                "llvm.masked.store.v4f64.p0")
            b.call(fn, [val, ptr, _c32(8), mask])


def _store_rows3(b, ary, i, cols, lane_mask):
    """Write columns cols (three <4 x double>) to rows i .. i + 3 of a C (n, 3) float64
    array, only the rows whose lane is set in lane_mask (<4 x i1>)."""
    p = _rows3_ptr(b, ary, i)
    for k, (v, sel) in enumerate(zip(_interleave3(b, *cols), ([0, 0, 0, 1], [1, 1, 2, 2], [2, 3, 3, 3]))):
        m = b.shuffle_vector(lane_mask, lane_mask, ir.Constant(ir.VectorType(_I32, 4), sel))
        _masked_store(b, v, b.bitcast(b.gep(p, [_c64(4 * k)]), _V4.as_pointer()), m)


@intrinsic
def _integrate4(typingctx, dt, lin_damp, half_skin2, fb, k0, i, pos, vel, quat, omega, mass, inertia, pos_ref,
                pos_o, vel_o, quat_o, omega_o, disp2):
    """element_pass's semi-implicit Euler step for the four consecutive elements i .. i + 3,
    one per vector lane, whose forces and torques are fb[k0 + l, 0:6] (N, N m), after the
    linear damping, and that are integrated when fb[k0 + l, 7] != 0 (the lanes at 0 write
    nothing). The same operations in the same order as the scalar step (_integrate1, no
    fused multiply-add), so the outputs are bit for bit the scalar ones:
    v' = v + (F - lin_damp m v) dt/m, x' = x + dt v', disp2 = |x' - pos_ref|^2,
    w' = w + T dt/I, q' = _qintegrate(q, w', dt) on its common path (|w'| dt / 2 < 0.02,
    normalised by the series). Returns (lanes, bit l set, whose q' needs the scalar
    _qintegrate: a larger rotation or a norm drift past 1e-6; their quat_o row is not
    written), (the number of written lanes with not disp2 <= half_skin2)). Each row
    block (12 doubles of an (n, 3) array, 16 of quat) is read and written as whole
    vectors. Arrays C-contiguous float64: pos, vel, omega, pos_ref, pos_o, vel_o, omega_o
    (n, 3), quat, quat_o (n, 4), mass, inertia, disp2 (n,), fb (>= k0 + 4, 8)."""
    for arr in (pos, vel, omega, pos_ref, pos_o, vel_o, omega_o, quat, quat_o, fb):
        if not _is_c_array(arr, 2, types.float64):
            return None
    for arr in (mass, inertia, disp2):
        if not _is_c_array(arr, 1, types.float64):
            return None
    sig = types.UniTuple(types.int64, 2)(dt, lin_damp, half_skin2, fb, k0, i, pos, vel, quat, omega, mass,
                                         inertia, pos_ref, pos_o, vel_o, quat_o, omega_o, disp2)

    def codegen(context, builder, signature, args):
        b = builder
        afb = context.make_array(signature.args[3])(context, b, args[3])
        (apos, avel, aquat, aom, amass, ainer, aref, apos_o, avel_o, aquat_o, aom_o, ad2) = (
            context.make_array(signature.args[k])(context, b, args[k]) for k in range(6, 18))

        def splat(k):
            v = context.cast(b, args[k], signature.args[k], types.float64)
            return _shuffle(b, b.insert_element(ir.Constant(_V4, ir.Undefined), v, _c32(0)),
                            ir.Constant(_V4, ir.Undefined), [0, 0, 0, 0])
        dt, lin_damp, hs2 = splat(0), splat(1), splat(2)
        k0 = context.cast(b, args[4], signature.args[4], types.intp)
        i = context.cast(b, args[5], signature.args[5], types.intp)
        zero = _vec_constant(0.0)
        one = _vec_constant(1.0)
        rows = [b.gep(b.bitcast(_row_ptr(b, afb, b.add(k0, _c64(l))), _D.as_pointer()), [_c64(0)]) for l in range(4)]
        lo = [b.load(b.bitcast(r, _V4.as_pointer()), align=8) for r in rows]
        hi = [b.load(b.gep(b.bitcast(r, _V4.as_pointer()), [_c64(1)]), align=8) for r in rows]
        fx, fy, fz, tx = _transpose4(b, lo, 4)
        ty, tz, _, flag = _transpose4(b, hi, 4)
        on = b.fcmp_unordered("!=", flag, zero)
        m = b.load(b.bitcast(b.gep(amass.data, [i]), _V4.as_pointer()), align=8)
        inert = b.load(b.bitcast(b.gep(ainer.data, [i]), _V4.as_pointer()), align=8)
        # translation (as the scalar lines: f -= lin_damp * m * v; im = dt / m; ...)
        vx, vy, vz = _load_rows3(b, avel, i)
        ldm = b.fmul(lin_damp, m)
        fx, fy, fz = (b.fsub(f, b.fmul(ldm, v)) for f, v in ((fx, vx), (fy, vy), (fz, vz)))
        im = b.fdiv(dt, m)
        nvx, nvy, nvz = (b.fadd(v, b.fmul(f, im)) for v, f in ((vx, fx), (vy, fy), (vz, fz)))
        _store_rows3(b, avel_o, i, (nvx, nvy, nvz), on)
        px, py, pz = _load_rows3(b, apos, i)
        npx, npy, npz = (b.fadd(p, b.fmul(dt, v)) for p, v in ((px, nvx), (py, nvy), (pz, nvz)))
        _store_rows3(b, apos_o, i, (npx, npy, npz), on)
        rx, ry, rz = _load_rows3(b, aref, i)
        ex, ey, ez = b.fsub(npx, rx), b.fsub(npy, ry), b.fsub(npz, rz)
        d2 = b.fadd(b.fadd(b.fmul(ex, ex), b.fmul(ey, ey)), b.fmul(ez, ez))
        _masked_store(b, d2, b.bitcast(b.gep(ad2.data, [i]), _V4.as_pointer()), on)
        moved = b.and_(on, b.fcmp_unordered(">", d2, hs2))        # not (d2 <= half_skin2)
        # rotation
        ii = b.fdiv(dt, inert)
        wx0, wy0, wz0 = _load_rows3(b, aom, i)
        wx, wy, wz = (b.fadd(w, b.fmul(t, ii)) for w, t in ((wx0, tx), (wy0, ty), (wz0, tz)))
        _store_rows3(b, aom_o, i, (wx, wy, wz), on)
        # _qintegrate, its common path
        w2 = b.fadd(b.fadd(b.fmul(wx, wx), b.fmul(wy, wy)), b.fmul(wz, wz))
        h2 = b.fmul(b.fmul(_vec_constant(0.25), b.fmul(dt, dt)), w2)
        still = b.fcmp_ordered("<", h2, _vec_constant(0.25e-24))
        series = b.fcmp_ordered("<", h2, _vec_constant(0.0004))

        def horner(c0, c1, c2, c3):     # c0 - h2 (c1 - h2 (c2 - h2 c3))
            return b.fsub(_vec_constant(c0), b.fmul(h2, b.fsub(_vec_constant(c1), b.fmul(
                h2, b.fsub(_vec_constant(c2), b.fmul(h2, _vec_constant(c3)))))))
        s = b.fmul(b.fmul(_vec_constant(0.5), dt), horner(1.0, 1.0 / 6.0, 1.0 / 120.0, 1.0 / 5040.0))
        aw = horner(1.0, 0.5, 1.0 / 24.0, 1.0 / 720.0)
        ax, ay, az = b.fmul(wx, s), b.fmul(wy, s), b.fmul(wz, s)
        qrows = [b.load(_row_ptr(b, aquat, b.add(i, _c64(l))), align=8) for l in range(4)]
        qx, qy, qz, qw = _transpose4(b, qrows, 4)
        add, sub, mul = b.fadd, b.fsub, b.fmul
        qrx = sub(add(add(mul(aw, qx), mul(ax, qw)), mul(ay, qz)), mul(az, qy))
        qry = add(add(sub(mul(aw, qy), mul(ax, qz)), mul(ay, qw)), mul(az, qx))
        qrz = add(sub(add(mul(aw, qz), mul(ax, qy)), mul(ay, qx)), mul(az, qw))
        qrw = sub(sub(sub(mul(aw, qw), mul(ax, qx)), mul(ay, qy)), mul(az, qz))
        e = sub(add(add(add(mul(qrx, qrx), mul(qry, qry)), mul(qrz, qrz)), mul(qrw, qrw)), one)
        fabs = cgutils.get_or_insert_function(b.module, ir.FunctionType(_V4, [_V4]), "llvm.fabs.v4f64")
        near = b.fcmp_ordered("<", b.call(fabs, [e]), _vec_constant(1e-6))
        nrm = sub(one, mul(e, sub(_vec_constant(0.5), mul(_vec_constant(0.375), e))))
        out = [b.select(still, q, mul(r, nrm)) for q, r in ((qx, qrx), (qy, qry), (qz, qrz), (qw, qrw))]
        # lanes for the scalar path: integrated, rotating, and off the series or its norm bound
        slow = b.and_(b.and_(on, b.not_(still)), b.not_(b.and_(series, near)))
        fast = b.and_(on, b.not_(slow))
        qcols = _transpose4(b, out, 4)
        for l in range(4):
            with b.if_then(b.extract_element(fast, _c32(l)), likely=True):
                b.store(qcols[l], _row_ptr(b, aquat_o, b.add(i, _c64(l))), align=8)
        slow_bits = b.zext(b.bitcast(slow, ir.IntType(4)), _I64)
        ctpop = cgutils.get_or_insert_function(b.module, ir.FunctionType(ir.IntType(4), [ir.IntType(4)]),
                                               "llvm.ctpop.i4")
        n_moved = b.zext(b.call(ctpop, [b.bitcast(moved, ir.IntType(4))]), _I64)
        return context.make_tuple(b, signature.return_type, [slow_bits, n_moved])
    return sig, codegen


@njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, inline="always")
def _qrot(qx, qy, qz, qw, vx, vy, vz):
    # v' = v + 2w (u x v) + 2 u x (u x v)
    tx, ty, tz = _cross(qx, qy, qz, vx, vy, vz)
    tx *= 2.0
    ty *= 2.0
    tz *= 2.0
    cx, cy, cz = _cross(qx, qy, qz, tx, ty, tz)
    return vx + qw * tx + cx, vy + qw * ty + cy, vz + qw * tz + cz


@njit(cache=True, inline="always")
def _qrot_inv(qx, qy, qz, qw, vx, vy, vz):
    return _qrot(-qx, -qy, -qz, qw, vx, vy, vz)


@njit(cache=True, inline="always")
def _qintegrate(qx, qy, qz, qw, wx, wy, wz, dt):
    """q' = exp(0.5 * omega * dt) (x) q, omega in world axes; normalised.
    The common case takes no square root and no division (element_pass: -10 %): the
    half angle enters through h^2 = (|w| dt / 2)^2 only, and q' (|q'|^2 = 1 + e, e of the
    order of rounding) is normalised by 1/sqrt(1 + e) = 1 - e/2 + 3 e^2/8 (error 5/16 |e|^3,
    below 1e-18 while |e| < 1e-6; beyond that the exact 1/sqrt)."""
    w2 = wx * wx + wy * wy + wz * wz
    h2 = 0.25 * (dt * dt) * w2
    if h2 < 0.25e-24:            # |w| dt < 1e-12: no rotation
        return qx, qy, qz, qw
    if h2 < 0.0004:
        # |w| dt / 2 < 0.02 (every realistic substep): Taylor series of sin(h)/h and
        # cos(h); the next terms are below 1e-14 relative here and it is 3x cheaper.
        s = 0.5 * dt * (1.0 - h2 * (1.0 / 6.0 - h2 * (1.0 / 120.0 - h2 * (1.0 / 5040.0))))
        aw = 1.0 - h2 * (0.5 - h2 * (1.0 / 24.0 - h2 * (1.0 / 720.0)))
    else:
        th = np.sqrt(w2) * dt
        h = 0.5 * th
        s = np.sin(h) / th * dt
        aw = np.cos(h)
    ax, ay, az = wx * s, wy * s, wz * s
    # (a) (x) (q)
    rx = aw * qx + ax * qw + ay * qz - az * qy
    ry = aw * qy - ax * qz + ay * qw + az * qx
    rz = aw * qz + ax * qy - ay * qx + az * qw
    rw = aw * qw - ax * qx - ay * qy - az * qz
    e = (rx * rx + ry * ry + rz * rz + rw * rw) - 1.0
    if abs(e) < 1e-6:
        n = 1.0 - e * (0.5 - 0.375 * e)
    else:
        n = 1.0 / np.sqrt(1.0 + e)
    return rx * n, ry * n, rz * n, rw * n


@njit(cache=True, inline="always")
def _integrate1(dt, lin_damp, half_skin2, fb, k, i, pos, vel, quat, omega, mass, inertia, pos_ref,
                pos_o, vel_o, quat_o, omega_o, disp2):
    """element_pass's semi-implicit Euler step of element i, its force and torque fb[k, 0:6]
    (see _integrate4, which does the same four at a time). Returns 1 if not
    disp2[i] <= half_skin2, else 0."""
    m = mass[i]
    fx = fb[k, 0] - lin_damp * m * vel[i, 0]
    fy = fb[k, 1] - lin_damp * m * vel[i, 1]
    fz = fb[k, 2] - lin_damp * m * vel[i, 2]
    im = dt / m
    vx = vel[i, 0] + fx * im
    vy = vel[i, 1] + fy * im
    vz = vel[i, 2] + fz * im
    vel_o[i, 0] = vx
    vel_o[i, 1] = vy
    vel_o[i, 2] = vz
    pos_o[i, 0] = pos[i, 0] + dt * vx
    pos_o[i, 1] = pos[i, 1] + dt * vy
    pos_o[i, 2] = pos[i, 2] + dt * vz
    d2 = _disp2(pos_o, pos_ref, i)
    disp2[i] = d2
    ii = dt / inertia[i]
    wx = omega[i, 0] + fb[k, 3] * ii
    wy = omega[i, 1] + fb[k, 4] * ii
    wz = omega[i, 2] + fb[k, 5] * ii
    omega_o[i, 0] = wx
    omega_o[i, 1] = wy
    omega_o[i, 2] = wz
    _rotate(i, quat, wx, wy, wz, dt, quat_o)
    return 0 if d2 <= half_skin2 else 1     # not (d2 <= ...) also counts NaN


@njit(cache=True, inline="always")
def _rotate(i, quat, wx, wy, wz, dt, quat_o):
    """quat_o[i] = _qintegrate(quat[i], w, dt): element_pass's orientation step (by
    _integrate1, and for the lanes _integrate4 leaves to the scalar code)."""
    q0, q1, q2, q3 = _qintegrate(quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], wx, wy, wz, dt)
    quat_o[i, 0] = q0
    quat_o[i, 1] = q1
    quat_o[i, 2] = q2
    quat_o[i, 3] = q3


@njit(cache=True, inline="always")
def _disp2(pos, pos_ref, i):
    """|x_i - pos_ref_i|^2 (m^2): an element's displacement since its candidate row was built."""
    return ((pos[i, 0] - pos_ref[i, 0]) ** 2 + (pos[i, 1] - pos_ref[i, 1]) ** 2
            + (pos[i, 2] - pos_ref[i, 2]) ** 2)


@njit(cache=True, inline="always")
def _mix(a, b):
    """Pair value of two per-object constants: harmonic mean (= a when a == b)."""
    if a + b <= 0.0:
        return 0.0
    return 2.0 * a * b / (a + b)


@njit(cache=True, inline="always")
def _contact_general(nx, ny, nz, delta, lix, liy, liz, ljx, ljy, ljz,
                     vix, viy, viz, wix, wiy, wiz, vjx, vjy, vjz, wjx, wjy, wjz, k, en, et):
    """Linear spring + normal dashpot + tangential dashpot (Sect. 3.1.2).

    n: unit normal from body i towards body j; delta > 0: overlap (m); li / lj: lever
    arms from the centres of i and j to the common contact point. Returns the force on i
    and the torques on i and on j (j receives -F at the same point, so linear and angular
    momentum are conserved exactly).
    """
    cx, cy, cz = _cross(wix, wiy, wiz, lix, liy, liz)
    dx, dy, dz = _cross(wjx, wjy, wjz, ljx, ljy, ljz)
    rvx = vjx + dx - vix - cx
    rvy = vjy + dy - viy - cy
    rvz = vjz + dz - viz - cz
    vn = rvx * nx + rvy * ny + rvz * nz
    fn = -k * delta + en * vn
    fx = fn * nx + et * (rvx - vn * nx)
    fy = fn * ny + et * (rvy - vn * ny)
    fz = fn * nz + et * (rvz - vn * nz)
    tix, tiy, tiz = _cross(lix, liy, liz, fx, fy, fz)
    tjx, tjy, tjz = _cross(ljx, ljy, ljz, -fx, -fy, -fz)
    return fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz


@njit(cache=True, inline="always")
def _contact_spheres(i, j, pos, vel, omega, radius, k, en, et):
    """Contact of spheres i, j. Returns (hit, F on i, torque on i, torque on j)."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    rs = radius[i] + radius[j]
    d2 = dx * dx + dy * dy + dz * dz
    if d2 >= rs * rs:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    d = np.sqrt(d2)
    if d > 0.0:
        nx, ny, nz = dx / d, dy / d, dz / d
    else:
        nx, ny, nz = 0.0, 0.0, 1.0 if i < j else -1.0
    delta = rs - d
    li = radius[i] - 0.5 * delta
    lj = -(radius[j] - 0.5 * delta)
    r = _contact_general(nx, ny, nz, delta, li * nx, li * ny, li * nz, lj * nx, lj * ny, lj * nz,
                         vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                         vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
    return True, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]


@njit(cache=True, inline="always")
def _contact_sphere_box(i, j, hx, hy, hz, pos, vel, quat, omega, radius, k, en, et):
    """Sphere i against oriented box j (half extents h). Same returns as _contact_spheres."""
    qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    px, py, pz = _qrot_inv(qx, qy, qz, qw, pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2])
    r = radius[i]
    inside = abs(px) <= hx and abs(py) <= hy and abs(pz) <= hz
    if not inside:
        sx = min(max(px, -hx), hx)
        sy = min(max(py, -hy), hy)
        sz = min(max(pz, -hz), hz)
        ex, ey, ez = sx - px, sy - py, sz - pz
        d2 = ex * ex + ey * ey + ez * ez
        if d2 >= r * r:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        d = np.sqrt(d2)
        lnx, lny, lnz = ex / d, ey / d, ez / d
        delta = r - d
    else:
        gx, gy, gz = hx - abs(px), hy - abs(py), hz - abs(pz)
        sx, sy, sz = px, py, pz
        lnx, lny, lnz = 0.0, 0.0, 0.0
        if gx <= gy and gx <= gz:
            sgn = 1.0 if px >= 0 else -1.0
            sx = sgn * hx
            lnx = -sgn
            delta = r + gx
        elif gy <= gz:
            sgn = 1.0 if py >= 0 else -1.0
            sy = sgn * hy
            lny = -sgn
            delta = r + gy
        else:
            sgn = 1.0 if pz >= 0 else -1.0
            sz = sgn * hz
            lnz = -sgn
            delta = r + gz
    nx, ny, nz = _qrot(qx, qy, qz, qw, lnx, lny, lnz)
    cx, cy, cz = _qrot(qx, qy, qz, qw, sx, sy, sz)  # contact point relative to box centre
    lix = cx + pos[j, 0] - pos[i, 0]
    liy = cy + pos[j, 1] - pos[i, 1]
    liz = cz + pos[j, 2] - pos[i, 2]
    res = _contact_general(nx, ny, nz, delta, lix, liy, liz, cx, cy, cz,
                           vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                           vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
    return True, res[0], res[1], res[2], res[3], res[4], res[5], res[6], res[7], res[8]


@njit(cache=True, inline="always")
def _contact_large(i, j, bb, oi, oj, mat, large_kind, large_half, pos, vel, quat, omega, radius):
    """Contact of small element i (object oi) with large body bb = element j (object oj):
    the pair's mixed constants, then the sphere or box law by the body's kind. The
    element pass (force on i) and the large pass (the reaction on j) both call this, so
    the two sides of a contact come from one computation of the same law."""
    k = _mix(mat[oi, K_CN], mat[oj, K_CN])
    en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
    et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
    if large_kind[bb] == LARGE_SPHERE:
        return _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
    return _contact_sphere_box(i, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                               pos, vel, quat, omega, radius, k, en, et)


@njit(cache=True, inline="always")
def _in_polygon(qx, qy, qz, p, poly_n, poly_ptr, poly_verts):
    """Is the point q (in the plane of convex polygon p) inside it?"""
    nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
    a = poly_ptr[p]
    b = poly_ptr[p + 1]
    for e in range(a, b):
        f = e + 1 if e + 1 < b else a
        ex = poly_verts[f, 0] - poly_verts[e, 0]
        ey = poly_verts[f, 1] - poly_verts[e, 1]
        ez = poly_verts[f, 2] - poly_verts[e, 2]
        # inward edge normal = n x e (polygon counter-clockwise seen from +n)
        mx, my, mz = _cross(nx, ny, nz, ex, ey, ez)
        if (qx - poly_verts[e, 0]) * mx + (qy - poly_verts[e, 1]) * my + (qz - poly_verts[e, 2]) * mz < 0.0:
            return False
    return True


@njit(cache=True, inline="always")
def _point_polygon(px, py, pz, r, p, poly_n, poly_d, poly_ptr, poly_verts):
    """Sphere (centre p, radius r) against convex polygon p. Returns (hit, n towards the
    polygon, overlap, contact point). The polygon is one-sided: centres more than r
    behind its plane do not touch it."""
    nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
    s = px * nx + py * ny + pz * nz - poly_d[p]
    if s >= r or s <= -r:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    qx, qy, qz = px - s * nx, py - s * ny, pz - s * nz
    a = poly_ptr[p]
    b = poly_ptr[p + 1]
    inside = _in_polygon(qx, qy, qz, p, poly_n, poly_ptr, poly_verts)
    if inside:
        return True, -nx, -ny, -nz, r - s, qx, qy, qz
    if s <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    best = 1e300
    bx, by, bz = 0.0, 0.0, 0.0
    for e in range(a, b):
        f = e + 1 if e + 1 < b else a
        ax, ay, az = poly_verts[e, 0], poly_verts[e, 1], poly_verts[e, 2]
        ex, ey, ez = poly_verts[f, 0] - ax, poly_verts[f, 1] - ay, poly_verts[f, 2] - az
        l2 = ex * ex + ey * ey + ez * ez
        t = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / l2 if l2 > 0 else 0.0
        t = min(max(t, 0.0), 1.0)
        cx, cy, cz = ax + t * ex, ay + t * ey, az + t * ez
        d2 = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
        if d2 < best:
            best = d2
            bx, by, bz = cx, cy, cz
    if best >= r * r:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    d = np.sqrt(best)
    return True, (bx - px) / d, (by - py) / d, (bz - pz) / d, r - d, bx, by, bz


@njit(cache=True, inline="always")
def _polygons_on_sphere(i, r, pos, vel, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat,
                        fx, fy, fz, tx, ty, tz):
    """(fx, fy, fz, tx, ty, tz) plus the contact force and torque of each floor / wall
    polygon on sphere i of radius r, added in polygon order (each polygon's own k_n,
    eta_n, eta_t from poly_mat (P, 3); the polygon does not move). The element pass
    (small elements) and the large pass (large spheres) both add theirs through this."""
    for p in range(poly_d.shape[0]):
        hit, nx, ny, nz, delta, qx, qy, qz = _point_polygon(pos[i, 0], pos[i, 1], pos[i, 2], r, p,
                                                            poly_n, poly_d, poly_ptr, poly_verts)
        if hit:
            li = r - 0.5 * delta
            r2 = _contact_general(nx, ny, nz, delta, li * nx, li * ny, li * nz, 0.0, 0.0, 0.0,
                                  vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                  poly_mat[p, 0], poly_mat[p, 1], poly_mat[p, 2])
            fx += r2[0]
            fy += r2[1]
            fz += r2[2]
            tx += r2[3]
            ty += r2[4]
            tz += r2[5]
    return fx, fy, fz, tx, ty, tz


# ------------------------------------------------------------------ uniform grid
@njit(cache=True)
def grid_params(pos, use, h_min, max_cells):
    """Axis-aligned grid over the elements with use[i] != 0: cell size h >= h_min
    (enlarged only if the box would need more than max_cells cells). Returns
    (ok, lo (3,), h, dims (3,) int64); ok False when a used position is not finite."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    n = pos.shape[0]
    for i in range(n):
        if use[i]:
            for a in range(3):
                v = pos[i, a]
                if not np.isfinite(v):
                    return False, lo, h_min, np.zeros(3, np.int64)
                if v < lo[a]:
                    lo[a] = v
                if v > hi[a]:
                    hi[a] = v
    dims = np.ones(3, np.int64)
    if not np.isfinite(lo[0]):
        lo[:] = 0.0
        return True, lo, h_min, dims
    h = h_min
    while True:
        tot = 1
        for a in range(3):
            dims[a] = int((hi[a] - lo[a]) / h) + 1
            tot *= dims[a]
        if tot <= max_cells:
            break
        h *= 1.5
    return True, lo, h, dims


@njit(cache=True, inline="always")
def _cell_of(x, y, z, lo, h, dims):
    cx = int((x - lo[0]) / h)
    cy = int((y - lo[1]) / h)
    cz = int((z - lo[2]) / h)
    cx = min(max(cx, 0), dims[0] - 1)
    cy = min(max(cy, 0), dims[1] - 1)
    cz = min(max(cz, 0), dims[2] - 1)
    return cx, cy, cz


@njit(cache=True)
def grid_build(pos, use, lo, h, dims, cell_start, cell_elems, elem_cell):
    """Counting sort of the used elements by cell; stable (index order within a cell).
    cell_start needs >= ncell + 1 entries, cell_elems and elem_cell >= n. Returns the
    number of binned elements."""
    n = pos.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    for c in range(ncell + 1):
        cell_start[c] = 0
    for i in range(n):
        if use[i]:
            cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
            c = (cz * dims[1] + cy) * dims[0] + cx
            elem_cell[i] = c
            cell_start[c + 1] += 1
        else:
            elem_cell[i] = -1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    m = cell_start[ncell]
    # descending scatter keeps index order within a cell and needs no scratch array:
    # afterwards cell_start[c + 1] holds the start of cell c; shift it back.
    for i in range(n - 1, -1, -1):
        c = elem_cell[i]
        if c >= 0:
            cell_start[c + 1] -= 1
            cell_elems[cell_start[c + 1]] = i
    for c in range(ncell):
        cell_start[c] = cell_start[c + 1]
    cell_start[ncell] = m
    return m


@njit(cache=True, parallel=True)
def grid_pairs_count(pos, radius, use, lo, h, dims, cell_start, cell_elems, counts):
    """Number of contact partners (distance < r_i + r_j) of each used element found by
    the 27-cell search; the same loop the force kernel uses (for tests)."""
    n = pos.shape[0]
    for i in prange(n):
        counts[i] = 0
        if not use[i]:
            continue
        cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
        c = 0
        for oz in range(-1, 2):
            z = cz + oz
            if z < 0 or z >= dims[2]:
                continue
            for oy in range(-1, 2):
                y = cy + oy
                if y < 0 or y >= dims[1]:
                    continue
                for ox in range(-1, 2):
                    x = cx + ox
                    if x < 0 or x >= dims[0]:
                        continue
                    cell = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cell], cell_start[cell + 1]):
                        j = cell_elems[q]
                        if j == i:
                            continue
                        dx = pos[j, 0] - pos[i, 0]
                        dy = pos[j, 1] - pos[i, 1]
                        dz = pos[j, 2] - pos[i, 2]
                        rs = radius[i] + radius[j]
                        if dx * dx + dy * dy + dz * dz < rs * rs:
                            c += 1
        counts[i] = c


@njit(cache=True, parallel=True)
def relax_displacements(pos, radius, lo, h, dims, cell_start, cell_elems, out, max_overlap, relax):
    """Packing relaxation (Sect. 3.1.1 step 3, contact force only): each element moves by
    ``relax`` times every overlap along the contact normal (the overdamped limit of the
    linear contact spring, velocity = force / damping; relax = 0.5 would separate an
    isolated pair in one step, smaller values avoid the jitter of many simultaneous
    contacts). Writes displacements to out; max_overlap[i] = largest overlap of i (m)."""
    n = pos.shape[0]
    for i in prange(n):
        cx, cy, cz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, h, dims)
        ux = 0.0
        uy = 0.0
        uz = 0.0
        mo = 0.0
        for oz in range(-1, 2):
            z = cz + oz
            if z < 0 or z >= dims[2]:
                continue
            for oy in range(-1, 2):
                y = cy + oy
                if y < 0 or y >= dims[1]:
                    continue
                for ox in range(-1, 2):
                    x = cx + ox
                    if x < 0 or x >= dims[0]:
                        continue
                    cell = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cell], cell_start[cell + 1]):
                        j = cell_elems[q]
                        if j == i:
                            continue
                        dx = pos[i, 0] - pos[j, 0]
                        dy = pos[i, 1] - pos[j, 1]
                        dz = pos[i, 2] - pos[j, 2]
                        rs = radius[i] + radius[j]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < rs * rs:
                            d = np.sqrt(d2)
                            ov = rs - d
                            if ov > mo:
                                mo = ov
                            if d > 1e-12 * rs:
                                s = relax * ov / d
                                ux += s * dx
                                uy += s * dy
                                uz += s * dz
                            else:
                                # coincident centres: separate along a fixed, index-ordered axis
                                sg = relax * ov if i > j else -relax * ov
                                ux += sg
        out[i, 0] = ux
        out[i, 1] = uy
        out[i, 2] = uz
        max_overlap[i] = mo


# ------------------------------------------------------------------ candidate (Verlet) lists
@njit(cache=True, inline="always")
def _nbr_scan(i, pos, radius, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx, intact,
              mark, w, stride, nbr_idx, extend, ext):
    """Candidates of element i (see nbr_build) written in the row of stride slots from
    slot w on; returns how many there are (more than stride - 1: the row overflowed).
    extend (a literal bool, folded by the compiler): the range to candidate j is widened
    by ext[j] (m), see local_refresh. mark (n,) uint8 must be 0 everywhere and is left
    so. The writes are unconditional (the slot index only advances on a hit, clamped to
    the row's last slot, which is scratch): a branch on the distance test here cost as
    much as the whole scan."""
    d0 = dims[0]
    d1 = dims[1]
    d2 = dims[2]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ri = radius[i] + skin
    cx, cy, cz = _cell_of(xi, yi, zi, lo, h, dims)
    x0 = max(cx - 1, 0)
    x1 = min(cx + 1, d0 - 1)
    for qq in range(sp_ptr[i], sp_ptr[i + 1]):
        mark[sp_other[qq]] = intact[sp_idx[qq]]
    c = 0
    last = stride - 1
    for z in range(max(cz - 1, 0), min(cz + 1, d2 - 1) + 1):
        for y in range(max(cy - 1, 0), min(cy + 1, d1 - 1) + 1):
            row = (z * d1 + y) * d0
            for q in range(cell_start[row + x0], cell_start[row + x1 + 1]):
                j = cell_elems[q]
                dx = pos[j, 0] - xi
                dy = pos[j, 1] - yi
                dz = pos[j, 2] - zi
                rs = ri + radius[j]
                if extend:
                    rs += ext[j]
                hit = (dx * dx + dy * dy + dz * dz < rs * rs) and j != i and mark[j] == 0
                nbr_idx[w + min(c, last)] = j
                c += 1 if hit else 0
    for qq in range(sp_ptr[i], sp_ptr[i + 1]):
        mark[sp_other[qq]] = 0
    return c


@njit(cache=True, parallel=True)
def nbr_build(pos, radius, use, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx, intact,
              counts, stride, nbr_idx, marks):
    """Candidate list from the 27-cell search: for each used element i, the used j != i with
    |x_i - x_j| < r_i + r_j + skin that are not joined to i by an intact pore spring (their
    contact is the spring's; a spring that breaks later adds its pair, see
    _row_append), in the fixed grid order (cells z, y, x; index order in a cell), in row i
    of fixed width stride: nbr_idx[i * stride : i * stride + counts[i]] (n * stride
    entries; the last slot of a row is scratch). Returns the largest count: above
    stride - 1 the rows overflowed (their tails are lost) and the caller must build again
    with wider rows. Leaving the bonded pairs out (97 % of the candidates of a standing
    wall) saves the element pass a test per candidate.
    The three cells x-1..x+1 of a grid row are adjacent in cell order, so each of the 9
    rows is one contiguous run of cell_elems (same order as cell by cell). Bonded pairs
    are found with a scratch row of marks (C, n) uint8, all 0, one row per chunk of
    elements: element i's intact springs are marked, its candidates read the mark, the
    marks are cleared (a linear search of i's springs per candidate cost 3x the whole scan).
    One pass into fixed rows instead of count, prefix sum, fill: 1114 -> 642 us for the
    2048-element wall after the impact (1 thread)."""
    n = pos.shape[0]
    nch = marks.shape[0]
    cmax = np.zeros(nch, np.int64)
    for ch in prange(nch):
        mark = marks[ch]
        m = 0
        for i in range(ch * n // nch, (ch + 1) * n // nch):
            c = 0
            if use[i]:
                c = _nbr_scan(i, pos, radius, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx,
                              intact, mark, i * stride, stride, nbr_idx, False, radius)
            counts[i] = c
            if c > m:
                m = c
        cmax[ch] = m
    return cmax.max()


@njit(cache=True, parallel=True)
def _refresh_rows(moved, pos, radius, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx, intact,
                  marks, stride, nbr_idx, ext, found):
    """New rows of the elements in moved (see local_refresh), in parallel: each writes only
    its own row; found[k] = the count of moved[k]'s row."""
    nm = moved.shape[0]
    nch = marks.shape[0]
    for ch in prange(nch):
        mark = marks[ch]
        for k in range(ch * nm // nch, (ch + 1) * nm // nch):
            m = moved[k]
            found[k] = _nbr_scan(m, pos, radius, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other,
                                 sp_idx, intact, mark, m * stride, stride, nbr_idx, True, ext)


@njit(cache=True)
def local_refresh(pos, radius, use, skin, refresh2, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx,
                  intact, marks, counts, stride, nbr_idx, disp2, pos_ref):
    """Update the candidate lists for the elements that moved more than sqrt(refresh2)
    (at most skin/2; see REFRESH_FRACTION) since their reference position (the set M,
    disp2 > refresh2) instead of rebuilding all.
    The grid (lo, h, dims, cell_start, cell_elems) must bin the current positions, with
    h >= largest 2 r + 1.5 skin. The new rows are found in parallel (marks: (C, n) uint8
    scratch, all 0), the appends are made serially in element order: deterministic.

    Each m in M gets pos_ref = pos (disp2 = 0) and a new row from the 27-cell search with
    the range to j widened by e_j = |x_j - pos_ref_j| (< skin/2 for j outside M); m is
    appended to the row of every j found there, unless it is in it already.
    Why no contact is missed (the skin argument, per pair): a pair (i, j) left out when
    i's row was last built at time t_b had |x_i - x_j| >= r_i + r_j + skin + e_j(t_b).
    Until i or j is refreshed again, i moves less than skin/2 from x_i(t_b) and j less
    than skin/2 + e_j(t_b) from x_j(t_b), so they stay apart. Rows only grow between
    full builds (stale entries cost a distance test).
    Returns False when a row would overflow: the caller then rebuilds everything."""
    n = pos.shape[0]
    nm = 0
    for i in range(n):
        if use[i] and not (disp2[i] <= refresh2):
            nm += 1
    moved = np.empty(nm, np.int64)
    nm = 0
    for i in range(n):
        if use[i] and not (disp2[i] <= refresh2):
            moved[nm] = i
            nm += 1
    for m in moved:
        for c in range(3):
            pos_ref[m, c] = pos[m, c]
        disp2[m] = 0.0
    ext = np.sqrt(disp2)
    found = np.empty(nm, np.int64)
    _refresh_rows(moved, pos, radius, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other, sp_idx, intact,
                  marks, stride, nbr_idx, ext, found)
    for k in range(nm):
        if found[k] > stride - 1:
            return False
        counts[moved[k]] = found[k]
    for k in range(nm):
        m = moved[k]
        w = m * stride
        for q in range(w, w + found[k]):
            if not _row_append(nbr_idx[q], m, counts, stride, nbr_idx):
                return False
    return True


@njit(cache=True, inline="always")
def _row_put(w, c, j, stride, nbr_idx):
    """Put j in the candidate row at nbr_idx[w:] holding c entries, unless it is there.
    The row's new count, or -1 if the row is full (stride - 1 entries)."""
    for k in range(w, w + c):
        if nbr_idx[k] == j:
            return c
    if c >= stride - 1:
        return -1
    nbr_idx[w + c] = j
    return c + 1


@njit(cache=True, inline="always")
def _row_append(i, j, counts, stride, nbr_idx):
    """Put j in i's candidate row unless it is there. False if the row is full."""
    c = _row_put(i * stride, counts[i], j, stride, nbr_idx)
    if c < 0:
        return False
    counts[i] = c
    return True


@njit(cache=True, inline="always")
def _pending_pairs(i, c, stride, nbr_idx, sp_ptr, sp_code, sp_broke, sp_other):
    """Element i's candidate row of c entries with the other ends of i's springs that
    broke in this substep (sp_broke) put after them in CSR order, as _row_append would
    (none twice, none already there, what fits): the new length, not stored in counts."""
    w = i * stride
    for q in range(sp_ptr[i], sp_ptr[i + 1]):
        if sp_broke[sp_code[q] >> 1]:
            c2 = _row_put(w, c, sp_other[q], stride, nbr_idx)
            if c2 < 0:
                break
            c = c2
    return c


@njit(cache=True)
def verify_candidates(pos, radius, use, sp_ptr, sp_other, sp_idx, intact, counts, stride, nbr_idx):
    """Brute force, O(n^2): the number of pairs of used elements in contact (closer than
    r_i + r_j) and not joined by an intact pore spring that are missing from either one's
    candidate row. 0 when the lists are right. For tests (run_substeps's verify_lists)."""
    n = pos.shape[0]
    miss = 0
    bonded = np.zeros(n, np.uint8)
    for i in range(n):
        if not use[i]:
            continue
        for qq in range(sp_ptr[i], sp_ptr[i + 1]):
            bonded[sp_other[qq]] = intact[sp_idx[qq]]
        for j in range(i + 1, n):
            if not use[j] or bonded[j]:
                continue
            d2 = (pos[j, 0] - pos[i, 0]) ** 2 + (pos[j, 1] - pos[i, 1]) ** 2 + (pos[j, 2] - pos[i, 2]) ** 2
            rs = radius[i] + radius[j]
            if d2 >= rs * rs:
                continue
            for a, b in ((i, j), (j, i)):
                found = False
                for k in range(a * stride, a * stride + counts[a]):
                    if nbr_idx[k] == b:
                        found = True
                        break
                if not found:
                    miss += 1
        for qq in range(sp_ptr[i], sp_ptr[i + 1]):
            bonded[sp_other[qq]] = 0
    return miss


# ------------------------------------------------------------------ pore springs
@njit(cache=True)
def spring_constants(pairs, obj, mat, rest, rest_len, geom, ends, obj_const):
    """The spring pass's inputs, made once per call of run_substeps (or kept by the caller)
    instead of a material lookup per spring and substep: geom (S, 4) per spring the rest
    offset (rest, m) and (break_strain * rest length)^2 (m^2); ends (S, 2) int32 the
    pairs (4 bytes an index: the pass reads them every substep); obj_const (n_objects, 4)
    per object k_p (N/m), eta_p (N s/m), cos(break_angle / 2) and 0."""
    S = pairs.shape[0]
    if (rest.shape[0] != S or rest_len.shape[0] != S or geom.shape[0] != S or ends.shape[0] != S
            or geom.shape[1] != 4 or ends.shape[1] != 2 or obj_const.shape[0] != mat.shape[0]
            or obj_const.shape[1] != 4):
        raise ValueError("spring_constants: rest, rest_len, geom (S, 4) and ends (S, 2) need one row per "
                         "spring and obj_const (n_objects, 4) one per object")
    if obj.shape[0] > 2 ** 31 - 1:
        raise ValueError("spring_constants: more than 2**31 - 1 elements: int32 spring ends cannot index them")
    for s in range(S):
        o = obj[pairs[s, 0]]
        lim = mat[o, BREAK_STRAIN] * rest_len[s]
        geom[s, 0] = rest[s, 0]
        geom[s, 1] = rest[s, 1]
        geom[s, 2] = rest[s, 2]
        geom[s, 3] = lim * lim
        ends[s, 0] = pairs[s, 0]
        ends[s, 1] = pairs[s, 1]
    for o in range(mat.shape[0]):
        obj_const[o, 0] = mat[o, K_P]
        obj_const[o, 1] = mat[o, ETA_P]
        obj_const[o, 2] = mat[o, COS_HALF_BREAK]
        obj_const[o, 3] = 0.0


# spring_pass: springs per block, one per lane of _spring_rows4's <4 x double> (fixed by
# that intrinsic: not a tuning knob)
SPRING_LANES = 4

# ------------------------------------------------------------------ load balance of the parallel passes
# spring_pass and element_pass hand out their work in chunks: each thread first takes the
# chunks of its own contiguous share, in order (the share numba's static split would give
# it, so the rows one pass writes are mostly read by the same core in the next), then
# helps with what is left of the other shares. numba's OpenMP backend splits a prange
# statically, so a thread that ran slower finished last while the other waited: on the
# 2-core VM the two vCPUs often run at different speeds (a neighbour on the host), and
# per-thread timers on the 2048-element wall_ball showed one share taking 68 us of the
# spring pass and the other 104 us (element pass 78 and 121). Which thread gets which
# chunk changes nothing in the results: every chunk writes only its own rows and
# elements, and the counts summed over chunks are integers.
# The loops over a chunk run on an unsigned index (np.uint64 range bounds): numba indexes
# arrays with a signed index through a negative-index fix-up, which the prange index had
# been spared; with a signed index the element pass ran 7 % slower on 1 thread.
BALANCE_SPRING_BLOCKS = 32     # spring_pass: blocks of SPRING_LANES springs per chunk
BALANCE_ELEMENTS = 32          # element_pass: elements per chunk
# fused_pass: elements per chunk (its spring part: the springs whose end a is in the
# chunk). Larger than element_pass's: with 32 the sweep was slower than the two passes
# (1M elements, 1 thread, AMD EPYC VM, kernels alone: 1.07), with 128 0.98, 256 0.91-0.92
# (131k and 1M), 1024 1.01; fewer, longer runs of each part (code, prefetch streams).
FUSE_ELEMENTS = 256
# EdemSim gives run_substeps fused_pass's plan from this many elements on. Whole runs of
# the standing slab, fused / two passes (AMD EPYC VM, 4 rounds alternated): 2048
# elements 1.02 on 1 thread, 1.15 on 2 (its coarser chunks balance two threads worse);
# 8192: 1.03 and 0.95; 16k 0.89 (1 thread), 131k 0.76 and 0.82, 1M 0.86 and 0.90.
FUSE_MIN_ELEMENTS = 16384
PART_STRIDE = 16               # int64 slots from one share to the next: 128 bytes, so no two shares
                               # touch one 64-byte line whatever the alignment of the array


@njit(cache=True)
def _shares(nchunks, nth):
    """Scheduler state for nth threads over nchunks chunks, PART_STRIDE slots per share p:
    slot PART_STRIDE p holds the next chunk of share p, which owns chunks
    [p nchunks / nth, (p + 1) nchunks / nth); slot PART_STRIDE p + 3 the share thread p
    takes from now; slots + 1, + 2 and + 4 are free for the thread's counts."""
    ctr = np.zeros(PART_STRIDE * nth, np.int64)
    for p in range(nth):
        ctr[PART_STRIDE * p] = p * nchunks // nth
        ctr[PART_STRIDE * p + 3] = p
    return ctr


@njit(cache=True, inline="always")
def _share_sum(ctr, nth, k):
    """Sum over the shares of the per-thread count kept in slot k of each share's slots."""
    tot = 0
    for p in range(nth):
        tot += ctr[PART_STRIDE * p + k]
    return tot


@njit(cache=True)
def _claim(ctr, t, nth, nchunks):
    """The next chunk for thread t (its own share first, then what is left of the others,
    in turn), or -1 when no share has chunks left. Each chunk goes to exactly one claim.
    The share thread t takes from lives in ctr: a first version kept it in a variable of
    the prange body, set from a (chunk, share) tuple returned from here, and under
    numba's parfor lowering one thread then stopped claiming with chunks left while the
    other took a chunk past the end."""
    p = ctr[PART_STRIDE * t + 3]
    while True:
        c = _fetch_add(ctr, PART_STRIDE * p, 1)
        if c < (p + 1) * nchunks // nth:
            ctr[PART_STRIDE * t + 3] = p
            return c
        p = p + 1 if p + 1 < nth else 0
        if p == t:
            ctr[PART_STRIDE * t + 3] = p
            return -1


@njit(cache=True, inline="always")
def _spring_blocks(s_lo, s_hi, pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, stretch, angle,
                   broke, brk, mark):
    """spring_pass on the springs s_lo <= s < s_hi, SPRING_LANES at a time from s_lo (each
    spring's row, flag and figures are its own: the grouping does not change them).
    With mark, brk[a] = brk[b] = 1 for the ends of every spring that breaks (fused_pass).
    Returns the number that break."""
    nb = 0
    for s0 in range(s_lo, s_hi, SPRING_LANES):
        nv = min(SPRING_LANES, s_hi - s0)
        any_intact = 0
        for k in range(nv):
            broke[s0 + k] = 0
            any_intact |= intact[s0 + k]
        if any_intact == 0:         # a block with no intact spring (broken parts): rows 0
            for k in range(nv):
                for c in range(8):
                    sp_row[s0 + k, c] = 0.0
            continue
        mask, d2, dot = _spring_rows4(pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, s0, nv)
        if mask == 0:
            continue
        for k in range(nv):
            if mask & (1 << k):
                s = s0 + k
                broke[s] = 1 if d2[k] > geom[s, 3] else 2
                nb += 1
                stretch[s] = np.sqrt(d2[k])
                angle[s] = 2.0 * np.arccos(min(dot[k], 1.0))
                if mark:
                    brk[ends[s, 0]] = 1
                    brk[ends[s, 1]] = 1
    return nb


@njit(cache=True, parallel=True)
def spring_pass(pos, vel, quat, omega, ends, geom, obj, obj_const, intact, sp_row, stretch, angle, broke, nth):
    """Per intact spring s = (a, b): co-rotated stretch, break test, force.

    dx = (x_b - x_a) - R_m d0, where d0 is the rest offset expressed in the pair's mean
    frame at creation and R_m the rotation of q_m = normalise(q_a + q_b) (q_b sign-aligned
    with q_a; applied as v + c (w p + u x p), p = u x v, c = 2 / |q_a + q_b|^2, without
    the square root). Force on a: F = k_p dx + eta_p D, on b: -F, both applied at the
    bond midpoint (torque 0.5 (x_b - x_a) x F on each), with D = (v_b - v_a) - w_m x (x_b - x_a)
    and w_m = (w_a + w_b) / 2: the spring conserves energy and the dashpot dissipates
    -eta_p |D|^2; linear and angular momentum are conserved exactly.
    Break: |dx| > break_strain * rest length (cause 1) or relative rotation angle
    2 acos|q_a . q_b| > break_angle (cause 2).
    Output, the spring's row sp_row[s] (S, 8), one 64-byte line when the array is 64-byte
    aligned: columns 0-2 the force on end a (N; end b gets its negative), 3 the energy
    k_p/2 |dx|^2 (J), 4-6 the torque (N m), the same on both ends: (mid - x_a) x F =
    (mid - x_b) x (-F); column 7 is 0. The energy is written for every spring
    intact at the start of the step, including those that break now, and 0 for the
    others; force and torque are 0 for a spring not intact or breaking now.
    The element pass gathers each of an element's rows (spring_codes). The writes here
    are contiguous: on the b ends' CSR slots they were scattered, and once the slots no
    longer fit a cache each waited for its line (spring + element pass, 1 thread, AMD
    EPYC VM: 131k elements 219-225 -> 195-199 ns/element, 1M 215 -> 194; 2048 the same).
    Four springs at a time, one per vector lane (_spring_rows4): the scalar loop was
    bound by the latency of each spring's chain (quaternions -> division -> rotation ->
    stretch), ~50 cycles a spring at ~3 instructions per cycle; four chains in one
    cost about what one did (1 thread, AMD EPYC VM, 2048-element wall: 83-85 -> 61
    ns/element). Rows bit-identical to the scalar loop on the three paper scenes.
    Arrays C-contiguous: pos, vel, omega (n, 3), quat (n, 4), obj (n,) int32 and, from
    spring_constants, ends (S, 2) int32, geom (S, 4), obj_const (n_objects, 4); intact (S,)
    uint8, sp_row (S, 8). nth: the number of threads to share the springs among (the
    caller's numba.get_num_threads(); see "load balance" above: the results do not depend
    on it). Returns the number of springs that break."""
    if pos.shape[1] != 3 or vel.shape[1] != 3 or omega.shape[1] != 3 or quat.shape[1] != 4:
        raise ValueError("spring_pass: pos, vel, omega need 3 columns and quat 4")
    if geom.shape[1] != 4 or obj_const.shape[1] != 4 or sp_row.shape[1] != 8 or ends.shape[1] != 2:
        raise ValueError("spring_pass: geom and obj_const need 4 columns, sp_row 8 and ends 2")
    S = ends.shape[0]
    if geom.shape[0] != S or sp_row.shape[0] != S or intact.shape[0] != S:
        raise ValueError("spring_pass: ends, geom, sp_row and intact need one row per spring")
    if obj.shape[0] != pos.shape[0]:
        raise ValueError("spring_pass: obj needs one entry per element")
    if nth < 1:
        raise ValueError("spring_pass: nth (the number of threads) must be at least 1")
    nch = (S + BALANCE_SPRING_BLOCKS * SPRING_LANES - 1) // (BALANCE_SPRING_BLOCKS * SPRING_LANES)
    ctr = _shares(nch, nth)
    for t in prange(nth):
        nb_t = 0
        while True:
            ch = _claim(ctr, t, nth, nch)
            if ch < 0:
                break
            s_lo = ch * BALANCE_SPRING_BLOCKS * SPRING_LANES
            nb_t += _spring_blocks(s_lo, min(s_lo + BALANCE_SPRING_BLOCKS * SPRING_LANES, S), pos, vel, quat, omega,
                                   ends, geom, obj, obj_const, intact, sp_row, stretch, angle, broke, broke, False)
        ctr[PART_STRIDE * t + 1] = nb_t
    return _share_sum(ctr, nth, 1)


@njit(cache=True)
def spring_codes(sp_idx, sp_sign, sp_code):
    """sp_code (2 S,) int32: for CSR slot q, 2 s + (1 if the slot's element is end b of
    spring s = sp_idx[q], 0 if end a): the element pass reads the spring's row and the
    sign of its force from one 4-byte index (int32: read every substep, memory traffic at
    1M elements). Raises ValueError when a code would not fit (more than 2**30 springs)."""
    if sp_idx.shape[0] != sp_code.shape[0] or sp_sign.shape[0] != sp_code.shape[0]:
        raise ValueError("spring_codes: sp_idx, sp_sign and sp_code need one entry per CSR slot")
    if sp_idx.shape[0] > 0 and 2 * sp_idx.max() + 1 > MAX_SPRING_CODE:
        raise ValueError("spring_codes: more than 2**30 pore springs: the int32 spring codes cannot index them")
    for q in range(sp_idx.shape[0]):
        sp_code[q] = 2 * sp_idx[q] + (1 if sp_sign[q] < 0 else 0)


def aligned_rows(n_rows, width=8, align=64):
    """np.zeros((n_rows, width)) float64 whose data starts on an ``align``-byte boundary,
    so that rows of 64 bytes are one cache line each (spring_pass's sp_row)."""
    pad = align // 8
    buf = np.zeros(n_rows * width + pad)
    off = (-buf.ctypes.data % align) // 8
    return buf[off:off + n_rows * width].reshape(n_rows, width)


# ------------------------------------------------------------------ element forces and integration
@njit(cache=True, inline="always")
def _element_chunk(c0, nk, fb, dt, gx, gy, gz, lin_damp, half_skin2, detect, pending, elems, kin, ext_force, mat,
                   springs, nbr_cnt, nbr_stride, nbr_idx, large, polys, outs, brk):
    """element_pass on the elements c0 <= i < c0 + nk (see there), with fb (>= nk, 8)
    float64 scratch. With pending (fused_pass), the pairs of the springs that broke in this
    substep are not in the candidate rows yet: an element with brk[i] set (cleared here)
    puts the other end of each of its springs with sp_broke set, in CSR order, past the
    end of its row (slots counts[i] ... without counting them), as run_substeps's
    _row_append will after the pass: the same candidates in the same order, so the
    same sums. A row that would overflow gets what fits; run_substeps then rebuilds and
    does the pass again. The arrays come in tuples, as _chunk_args makes them (a call with
    more than 30 arguments is compiled with *args, which numba cannot inline): elems
    (pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem), kin
    (kinematic, kin_body, kin_local, kin_next), springs (sp_ptr, sp_code, sp_row,
    sp_broke, sp_other), large (large_idx, large_kind, large_half), polys (poly_n,
    poly_d, poly_ptr, poly_verts, poly_mat), outs (pos_o, vel_o, quat_o, omega_o,
    pos_ref, disp2, w_out, frac). Returns (nf, n_moved) of the chunk."""
    pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem = elems
    kinematic, kin_body, kin_local, kin_next = kin
    sp_ptr, sp_code, sp_row, sp_broke, sp_other = springs
    large_idx, large_kind, large_half = large
    poly_n, poly_d, poly_ptr, poly_verts, poly_mat = polys
    pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac = outs
    n = pos.shape[0]
    B = large_idx.shape[0]
    nf = 0
    moved = 0
    for i in range(np.uint64(c0), np.uint64(c0 + nk)):
        si = np.int64(i)    # i for arithmetic (uint64 with int64 would give float64)
        kk = si - c0
        fb[kk, 7] = 0.0
        disp2[i] = 0.0
        frac[i] = 0
        bk = 0
        if pending:
            bk = brk[i]
            brk[i] = 0
        if not (active[i] and small[i]):
            if not small[i]:
                continue  # large bodies: written by large_pass
            for c in range(3):
                pos_o[i, c] = pos[i, c]
                vel_o[i, c] = vel[i, c]
                omega_o[i, c] = omega[i, c]
            for c in range(4):
                quat_o[i, c] = quat[i, c]
            continue
        if kinematic[i]:
            b = kin_body[i]
            bqx = kin_next[b, 3]
            bqy = kin_next[b, 4]
            bqz = kin_next[b, 5]
            bqw = kin_next[b, 6]
            rx, ry, rz = _qrot(bqx, bqy, bqz, bqw, kin_local[i, 0], kin_local[i, 1], kin_local[i, 2])
            bwx = kin_next[b, 10]
            bwy = kin_next[b, 11]
            bwz = kin_next[b, 12]
            ux, uy, uz = _cross(bwx, bwy, bwz, rx, ry, rz)
            pos_o[i, 0] = kin_next[b, 0] + rx
            pos_o[i, 1] = kin_next[b, 1] + ry
            pos_o[i, 2] = kin_next[b, 2] + rz
            d2 = _disp2(pos_o, pos_ref, i)
            disp2[i] = d2
            if not (d2 <= half_skin2):   # also catches NaN
                moved += 1
            vel_o[i, 0] = kin_next[b, 7] + ux
            vel_o[i, 1] = kin_next[b, 8] + uy
            vel_o[i, 2] = kin_next[b, 9] + uz
            omega_o[i, 0] = bwx
            omega_o[i, 1] = bwy
            omega_o[i, 2] = bwz
            quat_o[i, 0] = bqx
            quat_o[i, 1] = bqy
            quat_o[i, 2] = bqz
            quat_o[i, 3] = bqw
            continue
        oi = obj[i]
        m = mass[i]
        ri = radius[i]
        # 1. external force: gravity and any applied load (N)
        fx = m * gx + ext_force[i, 0]
        fy = m * gy + ext_force[i, 1]
        fz = m * gz + ext_force[i, 2]
        tx = 0.0
        ty = 0.0
        tz = 0.0
        # 2./4. contacts in the object and with other objects: one grid loop, two sums
        f1x = 0.0
        f1y = 0.0
        f1z = 0.0
        t1x = 0.0
        t1y = 0.0
        t1z = 0.0
        f2x = 0.0
        f2y = 0.0
        f2z = 0.0
        t2x = 0.0
        t2y = 0.0
        t2z = 0.0
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        _prefetch(nbr_idx, min(si + CANDIDATE_PREFETCH_AHEAD, n - 1) * nbr_stride)
        ncand = nbr_cnt[i]
        if bk:
            ncand = _pending_pairs(si, ncand, nbr_stride, nbr_idx, sp_ptr, sp_code, sp_broke, sp_other)
        for q in range(si * nbr_stride, si * nbr_stride + ncand):
            j = nbr_idx[q]
            ddx = pos[j, 0] - xi
            ddy = pos[j, 1] - yi
            ddz = pos[j, 2] - zi
            rs = ri + radius[j]
            if ddx * ddx + ddy * ddy + ddz * ddz >= rs * rs or not active[j]:
                continue
            oj = obj[j]
            k = _mix(mat[oi, K_CN], mat[oj, K_CN])
            en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
            et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
            r = _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
            if not r[0]:
                continue
            if oj == oi:
                f1x += r[1]
                f1y += r[2]
                f1z += r[3]
                t1x += r[4]
                t1y += r[5]
                t1z += r[6]
            else:
                f2x += r[1]
                f2y += r[2]
                f2z += r[3]
                t2x += r[4]
                t2y += r[5]
                t2z += r[6]
        fx += f1x
        fy += f1y
        fz += f1z
        tx += t1x
        ty += t1y
        tz += t1z
        # 3. pore springs, in CSR order (spring_pass and run_substeps leave zero force and
        # torque on every spring that is not intact, so no test is needed): the rows of
        # the element's springs, -F on end b, summed four columns at a time (_gather_rows;
        # the same sums, bit for bit, as the scalar loop it replaced: element pass, 1
        # thread, AMD EPYC VM, 2048-element wall 56-58 -> 47 ns/element)
        fx, fy, fz, w, tx, ty, tz = _gather_rows(sp_row, sp_code, sp_ptr[i], sp_ptr[si + 1],
                                                 fx, fy, fz, tx, ty, tz)
        w_out[i] = w
        if detect and edem[i] and w > 0.0:
            if (mat[oi, C_B] / (w / m)) ** 2 < ri:
                frac[i] = 1
                nf += 1
        # 4. other objects: elements (summed above), then large bodies
        fx += f2x
        fy += f2y
        fz += f2z
        tx += t2x
        ty += t2y
        tz += t2z
        for bb in range(B):
            j = large_idx[bb]
            if not active[j]:
                continue
            bdx = pos[j, 0] - xi
            bdy = pos[j, 1] - yi
            bdz = pos[j, 2] - zi
            brs = ri + radius[j]        # a box's radius bounds it: nothing touches beyond
            if bdx * bdx + bdy * bdy + bdz * bdz >= brs * brs:
                continue
            r = _contact_large(i, j, bb, oi, obj[j], mat, large_kind, large_half, pos, vel, quat, omega,
                               radius)
            if r[0]:
                fx += r[1]
                fy += r[2]
                fz += r[3]
                tx += r[4]
                ty += r[5]
                tz += r[6]
        # 5. floor and wall polygons (static)
        fx, fy, fz, tx, ty, tz = _polygons_on_sphere(i, ri, pos, vel, omega, poly_n, poly_d, poly_ptr,
                                                     poly_verts, poly_mat, fx, fy, fz, tx, ty, tz)
        fb[kk, 0] = fx
        fb[kk, 1] = fy
        fb[kk, 2] = fz
        fb[kk, 3] = tx
        fb[kk, 4] = ty
        fb[kk, 5] = tz
        fb[kk, 7] = 1.0
    # integrate: four elements a call, the rest one by one
    kk = 0
    while kk + 4 <= nk:
        slow, mv = _integrate4(dt, lin_damp, half_skin2, fb, kk, c0 + kk, pos, vel, quat, omega, mass,
                               inertia, pos_ref, pos_o, vel_o, quat_o, omega_o, disp2)
        moved += mv
        if slow != 0:
            for ll in range(4):
                if slow & (1 << ll):
                    e = c0 + kk + ll
                    _rotate(e, quat, omega_o[e, 0], omega_o[e, 1], omega_o[e, 2], dt, quat_o)
        kk += 4
    for k in range(kk, nk):
        if fb[k, 7] != 0.0:
            moved += _integrate1(dt, lin_damp, half_skin2, fb, k, c0 + k, pos, vel, quat, omega, mass,
                                   inertia, pos_ref, pos_o, vel_o, quat_o, omega_o, disp2)
    return nf, moved


@njit(cache=True, parallel=True)
def element_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj, active, small,
                 kinematic, kin_body, kin_local, kin_next,
                 ext_force, mat, sp_ptr, sp_code, sp_row,
                 nbr_cnt, nbr_stride, nbr_idx,
                 large_idx, large_kind, large_half,
                 poly_n, poly_d, poly_ptr, poly_verts, poly_mat,
                 pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, half_skin2, edem, detect, w_out, frac, nth):
    """Forces on every small (EDEM) element, then semi-implicit Euler:
    v' = v + dt F/m, x' = x + dt v', w' = w + dt T/I, q' = exp(dt w'/2) q.
    Forces are summed in the order of Sect. 4.1: gravity, contacts within the object,
    pore springs, contacts with other objects (elements and large bodies), floor/wall
    polygons (the polygon's own k_n, eta_n, eta_t from poly_mat (P, 3)). Two elements joined
    by an intact pore spring have no contact: the candidate rows leave such pairs out (the
    pore spring, linear in tension and compression, already resists approach; the contact
    acts once the spring is broken and run_substeps has put the pair in the rows). Elements that are not small are copied.
    Elements of kinematic EDEM objects take the pose of their body at the end of the
    substep, kin_next[kin_body[i]] (see kinematic_advance): x' = c' + R(q') kin_local[i],
    v' = v_b + w_b x R(q') kin_local[i], q' = q_b, w' = w_b; no force acts on them.
    disp2[i] = |x'_i - pos_ref_i|^2 (m^2) of every active small element, 0 for the others:
    run_substeps's candidate-list check of the next substep, done here to save a launch;
    n_moved = the number of them with disp2 > half_skin2 (m^2) or not finite, counted here
    to save a serial pass over the elements.

    Pore springs: for each CSR slot q of element i, the row of spring s = sp_code[q] >> 1
    (spring_codes; spring_pass's sp_row (S, 8), C-contiguous): force + or - (end a or b)
    columns 0-2, torque columns 4-6.
    Fracture energy, eq. (3)-(4), gathered with the spring forces: w_out[i] = W_I = the
    sum of the energy column sp_row[s, 3] over the element's springs intact at the start
    of the step (those breaking in this step count with their energy at break;
    spring_pass writes 0 for the others). With detect, an active EDEM
    element with R_max = (C_B / (W_I / m))^2 < r gets frac[i] = 1; returns how many.
    The caller then removes them and runs the pass again without detect (the outputs of
    this pass are discarded: it reads the start-of-step state only), so a fracturing
    element and its springs take no part in the step, as if tested before it.
    nth: the number of threads to share the elements among, as in spring_pass.
    The integration runs after the forces of a chunk's elements, four elements at a time
    (_integrate4, vector lanes; the chunk's last nk % 4 and any lane off the common
    quaternion path by the scalar code, bit for bit the same step): on the 2048-element
    wall_ball, 1 thread, the pass went 150.2 -> 133.2 us (AMD EPYC VM, alternated calls).
    Returns (nf, n_moved)."""
    if sp_row.shape[1] != 8:
        raise ValueError("element_pass: sp_row needs 8 columns (spring_pass)")
    n = pos.shape[0]
    if nth < 1:
        raise ValueError("element_pass: nth (the number of threads) must be at least 1")
    elems = (pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem)
    kin = (kinematic, kin_body, kin_local, kin_next)
    large = (large_idx, large_kind, large_half)
    polys = (poly_n, poly_d, poly_ptr, poly_verts, poly_mat)
    outs = (pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac)
    springs = (sp_ptr, sp_code, sp_row, frac, sp_ptr)    # no pending pairs: the last two unused
    nch = (n + BALANCE_ELEMENTS - 1) // BALANCE_ELEMENTS
    ctr = _shares(nch, nth)
    for t in prange(nth):
        nf_t = 0
        moved_t = 0
        fb = np.empty((BALANCE_ELEMENTS, 8))    # the chunk's forces and torques, column 7: integrate
        while True:
            ch = _claim(ctr, t, nth, nch)
            if ch < 0:
                break
            c0 = ch * BALANCE_ELEMENTS
            nf_c, mv_c = _element_chunk(c0, min(BALANCE_ELEMENTS, n - c0), fb, dt, gx, gy, gz, lin_damp, half_skin2,
                                        detect, False, elems, kin, ext_force, mat, springs, nbr_cnt, nbr_stride,
                                        nbr_idx, large, polys, outs, frac)
            nf_t += nf_c
            moved_t += mv_c
        ctr[PART_STRIDE * t + 1] = nf_t
        ctr[PART_STRIDE * t + 2] = moved_t
    return _share_sum(ctr, nth, 1), _share_sum(ctr, nth, 2)


@njit(cache=True)
def fuse_plan(ends, n, fz_lo, fz_rng):
    """fused_pass's plan for springs ends (S, 2) int32 over n elements, in chunks of
    FUSE_ELEMENTS elements (nch = ceil(n / FUSE_ELEMENTS)): fz_lo (nch + 1,) int64,
    the springs whose end a lies in chunk c are fz_lo[c] <= s < fz_lo[c + 1]; fz_rng
    (nch, 2) int64, the first and last chunk d whose springs (by end a) have an end in
    chunk c (c itself included). True when the springs are in order of end a, which the
    plan needs (EdemSim's are: Delaunay edges, sorted); False otherwise, and then
    run_substeps is to be given no plan."""
    nch = (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS
    S = ends.shape[0]
    if fz_lo.shape[0] != nch + 1 or fz_rng.shape[0] != nch or fz_rng.shape[1] != 2:
        raise ValueError("fuse_plan: fz_lo needs ceil(n / FUSE_ELEMENTS) + 1 entries and fz_rng one row per chunk")
    for c in range(nch):
        fz_rng[c, 0] = c
        fz_rng[c, 1] = c
    prev = 0
    for s in range(S):
        a = ends[s, 0]
        b = ends[s, 1]
        if a < prev or a < 0 or b < 0 or a >= n or b >= n:
            return False
        prev = a
        ca = a // FUSE_ELEMENTS
        cb = b // FUSE_ELEMENTS
        fz_rng[cb, 0] = min(fz_rng[cb, 0], ca)
        fz_rng[cb, 1] = max(fz_rng[cb, 1], ca)
    s = 0
    for c in range(nch + 1):
        while s < S and ends[s, 0] < c * FUSE_ELEMENTS:
            s += 1
        fz_lo[c] = s
    return True


@njit(cache=True, parallel=True)
def fused_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj, active, small,
               kinematic, kin_body, kin_local, kin_next,
               ext_force, mat, sp_ptr, sp_code, sp_other, ends, geom, obj_const, intact,
               sp_row, stretch, angle, broke,
               nbr_cnt, nbr_stride, nbr_idx,
               large_idx, large_kind, large_half,
               poly_n, poly_d, poly_ptr, poly_verts, poly_mat,
               pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, half_skin2, edem, detect, w_out, frac,
               fz_lo, fz_rng, fz_state, brk, nth):
    """spring_pass and element_pass in one sweep over the element chunks, so that each
    spring row is read back by the element pass while it is still in cache and each
    element's state is read by both while it is (at 1M elements the two passes each
    streamed the whole state and the rows through memory).
    Before the element part of chunk c, the spring part of every chunk d in
    fz_rng[c] (fuse_plan: the springs with end a in d, d's springs reaching c) has been
    done, by this thread or another: each spring part is claimed once (fz_state[d]) and
    published (fz_state[nch + d], release / acquire), a thread needing one claimed by
    another waits for it. No spring part waits for anything, so the sweep cannot lock
    up, whatever the number of threads that run it. The springs that break mark their
    ends in brk (n,) uint8, all 0 on entry and on return; the element part puts their
    pairs in its candidate rows for the substep (_element_chunk, pending): what
    run_substeps's _row_append does after the pass, for the substeps to come.
    fz_state (2 nch,) int64 scratch. Each row, sum and step is the one spring_pass and
    element_pass compute, in the same order: the results are theirs bit for bit, for any
    nth. Outputs as theirs; returns (nb, nf, n_moved)."""
    if sp_row.shape[1] != 8:
        raise ValueError("fused_pass: sp_row needs 8 columns")
    n = pos.shape[0]
    nch = fz_rng.shape[0]
    if nth < 1:
        raise ValueError("fused_pass: nth (the number of threads) must be at least 1")
    if (nch != (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS or fz_lo.shape[0] != nch + 1
            or fz_state.shape[0] != 2 * nch or brk.shape[0] != n or fz_lo[nch] != ends.shape[0]):
        raise ValueError("fused_pass: fz_lo, fz_rng (fuse_plan), fz_state and brk do not fit the elements and springs")
    elems = (pos, vel, quat, omega, radius, mass, inertia, obj, active, small, edem)
    kin = (kinematic, kin_body, kin_local, kin_next)
    large = (large_idx, large_kind, large_half)
    polys = (poly_n, poly_d, poly_ptr, poly_verts, poly_mat)
    outs = (pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, w_out, frac)
    springs = (sp_ptr, sp_code, sp_row, broke, sp_other)
    for c in range(2 * nch):
        fz_state[c] = 0
    ctr = _shares(nch, nth)
    for t in prange(nth):
        nb_t = 0
        nf_t = 0
        moved_t = 0
        fb = np.empty((FUSE_ELEMENTS, 8))
        while True:
            ch = _claim(ctr, t, nth, nch)
            if ch < 0:
                break
            for d in range(fz_rng[ch, 0], fz_rng[ch, 1] + 1):
                if _load_acquire(fz_state, nch + d) != 0:
                    continue
                if _fetch_add(fz_state, d, 1) == 0:
                    nb_t += _spring_blocks(fz_lo[d], fz_lo[d + 1], pos, vel, quat, omega, ends, geom, obj, obj_const,
                                           intact, sp_row, stretch, angle, broke, brk, True)
                    _store_release(fz_state, nch + d, 1)
                else:
                    while _load_acquire(fz_state, nch + d) == 0:
                        pass
            c0 = ch * FUSE_ELEMENTS
            nf_c, mv_c = _element_chunk(c0, min(FUSE_ELEMENTS, n - c0), fb, dt, gx, gy, gz, lin_damp, half_skin2,
                                        detect, True, elems, kin, ext_force, mat, springs, nbr_cnt, nbr_stride,
                                        nbr_idx, large, polys, outs, brk)
            nf_t += nf_c
            moved_t += mv_c
        ctr[PART_STRIDE * t + 1] = nb_t
        ctr[PART_STRIDE * t + 2] = nf_t
        ctr[PART_STRIDE * t + 4] = moved_t
    return _share_sum(ctr, nth, 1), _share_sum(ctr, nth, 2), _share_sum(ctr, nth, 4)


@njit(cache=True)
def _box_corners_in_box(i, j, hi, hj, pos, vel, quat, omega, k, en, et):
    """Corners of oriented box i that lie inside oriented box j (half extents hi, hj (3,)):
    each is a point contact along the normal of j's face nearest to it, depth = its
    distance to that face. Returns (F on i, torque on i, torque on j) summed over corners.
    Corner-face contacts only: two boxes meeting edge on edge (no corner inside the other)
    pass through each other; impactors and falling boxes meet corner or face first."""
    fx = fy = fz = tix = tiy = tiz = tjx = tjy = tjz = 0.0
    ax, ay, az, aw = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    bx, by, bz, bw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    for c in range(8):
        lx = hi[0] if (c & 1) else -hi[0]
        ly = hi[1] if (c & 2) else -hi[1]
        lz = hi[2] if (c & 4) else -hi[2]
        ox, oy, oz = _qrot(ax, ay, az, aw, lx, ly, lz)          # corner - centre of i
        px = pos[i, 0] + ox - pos[j, 0]
        py = pos[i, 1] + oy - pos[j, 1]
        pz = pos[i, 2] + oz - pos[j, 2]                          # corner - centre of j
        ux, uy, uz = _qrot_inv(bx, by, bz, bw, px, py, pz)       # in j's axes
        gx = hj[0] - abs(ux)
        gy = hj[1] - abs(uy)
        gz = hj[2] - abs(uz)
        if gx <= 0.0 or gy <= 0.0 or gz <= 0.0:
            continue
        mx, my, mz = 0.0, 0.0, 0.0
        if gx <= gy and gx <= gz:
            mx = 1.0 if ux >= 0 else -1.0
            d = gx
        elif gy <= gz:
            my = 1.0 if uy >= 0 else -1.0
            d = gy
        else:
            mz = 1.0 if uz >= 0 else -1.0
            d = gz
        nx, ny, nz = _qrot(bx, by, bz, bw, -mx, -my, -mz)       # from i towards j
        r = _contact_general(nx, ny, nz, d, ox, oy, oz, px, py, pz,
                             vel[i, 0], vel[i, 1], vel[i, 2], omega[i, 0], omega[i, 1], omega[i, 2],
                             vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2], k, en, et)
        fx += r[0]
        fy += r[1]
        fz += r[2]
        tix += r[3]
        tiy += r[4]
        tiz += r[5]
        tjx += r[6]
        tjy += r[7]
        tjz += r[8]
    return fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz


@njit(cache=True)
def _box_corner_floor(bb, j, hx, hy, hz, pos, vel, quat, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat):
    fx = fy = fz = tx = ty = tz = 0.0
    qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
    for c in range(8):
        lx = hx if (c & 1) else -hx
        ly = hy if (c & 2) else -hy
        lz = hz if (c & 4) else -hz
        ox, oy, oz = _qrot(qx, qy, qz, qw, lx, ly, lz)
        px, py, pz = pos[j, 0] + ox, pos[j, 1] + oy, pos[j, 2] + oz
        for p in range(poly_d.shape[0]):
            # a corner is a sphere of radius 0: penetration depth below the plane
            nx, ny, nz = poly_n[p, 0], poly_n[p, 1], poly_n[p, 2]
            s = px * nx + py * ny + pz * nz - poly_d[p]
            if s >= 0.0 or s < -(hx + hy + hz):
                continue
            if not _in_polygon(px - s * nx, py - s * ny, pz - s * nz, p, poly_n, poly_ptr, poly_verts):
                continue
            r = _contact_general(-nx, -ny, -nz, -s, ox, oy, oz, 0.0, 0.0, 0.0,
                                 vel[j, 0], vel[j, 1], vel[j, 2], omega[j, 0], omega[j, 1], omega[j, 2],
                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, poly_mat[p, 0], poly_mat[p, 1], poly_mat[p, 2])
            fx += r[0]
            fy += r[1]
            fz += r[2]
            tx += r[3]
            ty += r[4]
            tz += r[5]
    return fx, fy, fz, tx, ty, tz


@njit(cache=True)
def large_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj, active, small,
               kinematic, mat, lo, h, dims, cell_start, cell_elems, rmax_small,
               large_idx, large_kind, large_half, large_inertia,
               poly_n, poly_d, poly_ptr, poly_verts, poly_mat,
               pos_o, vel_o, quat_o, omega_o):
    """Large (rigid) bodies: contacts with small elements found from the grid cells
    overlapping the body's bounding box (the same contact functions as element_pass with
    the roles kept, so the reaction is the exact negative), with other large bodies
    (sphere-sphere, sphere-box, box-box by corners in the other box) and with the polygons.
    Kinematic bodies ignore forces and move with their set velocities.
    Rigid boxes integrate the full inertia tensor (Euler's equations, explicit)."""
    B = large_idx.shape[0]
    for bb in range(B):
        j = large_idx[bb]
        if not active[j]:
            for c in range(3):
                pos_o[j, c] = pos[j, c]
                vel_o[j, c] = vel[j, c]
                omega_o[j, c] = omega[j, c]
            for c in range(4):
                quat_o[j, c] = quat[j, c]
            continue
        if kinematic[j]:
            for c in range(3):
                vel_o[j, c] = vel[j, c]
                omega_o[j, c] = omega[j, c]
                pos_o[j, c] = pos[j, c] + dt * vel[j, c]
            q0, q1, q2, q3 = _qintegrate(quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3],
                                         omega[j, 0], omega[j, 1], omega[j, 2], dt)
            quat_o[j, 0] = q0
            quat_o[j, 1] = q1
            quat_o[j, 2] = q2
            quat_o[j, 3] = q3
            continue
        oj = obj[j]
        m = mass[j]
        fx = m * gx
        fy = m * gy
        fz = m * gz
        tx = 0.0
        ty = 0.0
        tz = 0.0
        # contacts with small elements
        ext = radius[j] + rmax_small
        ax0, ay0, az0 = _cell_of(pos[j, 0] - ext, pos[j, 1] - ext, pos[j, 2] - ext, lo, h, dims)
        ax1, ay1, az1 = _cell_of(pos[j, 0] + ext, pos[j, 1] + ext, pos[j, 2] + ext, lo, h, dims)
        # cells are clamped: a body entirely outside the grid box must not see edge cells
        inside = True
        for a in range(3):
            if pos[j, a] + ext < lo[a] or pos[j, a] - ext > lo[a] + h * dims[a]:
                inside = False
        if inside:
            for z in range(az0, az1 + 1):
                for y in range(ay0, ay1 + 1):
                    for x in range(ax0, ax1 + 1):
                        cell = (z * dims[1] + y) * dims[0] + x
                        for q in range(cell_start[cell], cell_start[cell + 1]):
                            i = cell_elems[q]
                            if not active[i]:
                                continue    # fractured since the grid was built
                            r = _contact_large(i, j, bb, obj[i], oj, mat, large_kind, large_half, pos, vel, quat,
                                               omega, radius)
                            if r[0]:
                                fx -= r[1]
                                fy -= r[2]
                                fz -= r[3]
                                tx += r[7]
                                ty += r[8]
                                tz += r[9]
        # other large bodies
        for cc in range(B):
            i = large_idx[cc]
            if cc == bb or not active[i]:
                continue
            oi = obj[i]
            k = _mix(mat[oi, K_CN], mat[oj, K_CN])
            en = _mix(mat[oi, ETA_CN], mat[oj, ETA_CN])
            et = _mix(mat[oi, ETA_CT], mat[oj, ETA_CT])
            kb = large_kind[bb]
            kc = large_kind[cc]
            if kb == LARGE_SPHERE and kc == LARGE_SPHERE:
                r = _contact_spheres(i, j, pos, vel, omega, radius, k, en, et)
                if r[0]:
                    fx -= r[1]
                    fy -= r[2]
                    fz -= r[3]
                    tx += r[7]
                    ty += r[8]
                    tz += r[9]
            elif kb == LARGE_BOX and kc == LARGE_SPHERE:
                r = _contact_sphere_box(i, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                                        pos, vel, quat, omega, radius, k, en, et)
                if r[0]:
                    fx -= r[1]
                    fy -= r[2]
                    fz -= r[3]
                    tx += r[7]
                    ty += r[8]
                    tz += r[9]
            elif kb == LARGE_BOX and kc == LARGE_BOX:
                # corners of this box (j) in the other (i), and of the other in this one;
                # the other body evaluates the same two calls, so forces are equal and opposite
                r = _box_corners_in_box(j, i, large_half[bb], large_half[cc], pos, vel, quat, omega, k, en, et)
                fx += r[0]
                fy += r[1]
                fz += r[2]
                tx += r[3]
                ty += r[4]
                tz += r[5]
                r = _box_corners_in_box(i, j, large_half[cc], large_half[bb], pos, vel, quat, omega, k, en, et)
                fx -= r[0]
                fy -= r[1]
                fz -= r[2]
                tx += r[6]
                ty += r[7]
                tz += r[8]
            elif kb == LARGE_SPHERE and kc == LARGE_BOX:
                r = _contact_sphere_box(j, i, large_half[cc, 0], large_half[cc, 1], large_half[cc, 2],
                                        pos, vel, quat, omega, radius, k, en, et)
                if r[0]:
                    fx += r[1]
                    fy += r[2]
                    fz += r[3]
                    tx += r[4]
                    ty += r[5]
                    tz += r[6]
        # polygons
        if large_kind[bb] == LARGE_SPHERE:
            fx, fy, fz, tx, ty, tz = _polygons_on_sphere(j, radius[j], pos, vel, omega, poly_n, poly_d, poly_ptr,
                                                         poly_verts, poly_mat, fx, fy, fz, tx, ty, tz)
        else:
            r3 = _box_corner_floor(bb, j, large_half[bb, 0], large_half[bb, 1], large_half[bb, 2],
                                   pos, vel, quat, omega, poly_n, poly_d, poly_ptr, poly_verts, poly_mat)
            fx += r3[0]
            fy += r3[1]
            fz += r3[2]
            tx += r3[3]
            ty += r3[4]
            tz += r3[5]
        fx -= lin_damp * m * vel[j, 0]
        fy -= lin_damp * m * vel[j, 1]
        fz -= lin_damp * m * vel[j, 2]
        vx = vel[j, 0] + dt * fx / m
        vy = vel[j, 1] + dt * fy / m
        vz = vel[j, 2] + dt * fz / m
        vel_o[j, 0] = vx
        vel_o[j, 1] = vy
        vel_o[j, 2] = vz
        pos_o[j, 0] = pos[j, 0] + dt * vx
        pos_o[j, 1] = pos[j, 1] + dt * vy
        pos_o[j, 2] = pos[j, 2] + dt * vz
        qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
        wx, wy, wz = omega[j, 0], omega[j, 1], omega[j, 2]
        if large_kind[bb] == LARGE_SPHERE:
            ii = dt / inertia[j]
            wx += tx * ii
            wy += ty * ii
            wz += tz * ii
        else:
            # body frame: w_b' = w_b + dt I^-1 (t_b - w_b x I w_b)
            bx, by, bz = _qrot_inv(qx, qy, qz, qw, wx, wy, wz)
            sx, sy, sz = _qrot_inv(qx, qy, qz, qw, tx, ty, tz)
            I0, I1, I2 = large_inertia[bb, 0], large_inertia[bb, 1], large_inertia[bb, 2]
            gx2, gy2, gz2 = _cross(bx, by, bz, I0 * bx, I1 * by, I2 * bz)
            bx += dt * (sx - gx2) / I0
            by += dt * (sy - gy2) / I1
            bz += dt * (sz - gz2) / I2
            wx, wy, wz = _qrot(qx, qy, qz, qw, bx, by, bz)
        omega_o[j, 0] = wx
        omega_o[j, 1] = wy
        omega_o[j, 2] = wz
        q0, q1, q2, q3 = _qintegrate(qx, qy, qz, qw, wx, wy, wz, dt)
        quat_o[j, 0] = q0
        quat_o[j, 1] = q1
        quat_o[j, 2] = q2
        quat_o[j, 3] = q3


# ------------------------------------------------------------------ driver
@njit(cache=True)
def kinematic_advance(dt, kin_pose, kin_next):
    """Pose of each kinematic EDEM body (K, 13: centre, quaternion x y z w, velocity,
    angular velocity) one substep on with its set velocities: c' = c + dt v,
    q' = exp(dt w / 2) q; velocities unchanged."""
    for b in range(kin_pose.shape[0]):
        for c in range(3):
            kin_next[b, c] = kin_pose[b, c] + dt * kin_pose[b, 7 + c]
        q0, q1, q2, q3 = _qintegrate(kin_pose[b, 3], kin_pose[b, 4], kin_pose[b, 5], kin_pose[b, 6],
                                     kin_pose[b, 10], kin_pose[b, 11], kin_pose[b, 12], dt)
        kin_next[b, 3] = q0
        kin_next[b, 4] = q1
        kin_next[b, 5] = q2
        kin_next[b, 6] = q3
        for c in range(6):
            kin_next[b, 7 + c] = kin_pose[b, 7 + c]


@njit(cache=True)
def _grid(pos, use, h_min, max_cells, cell_start, cell_elems, elem_cell):
    """grid_params + grid_build of the used elements' current positions; cell_start is
    replaced by a larger array when the grid needs more cells. Returns (ok, lo, h, dims,
    cell_start); ok False when a position is not finite."""
    ok, lo, h, dims = grid_params(pos, use, h_min, max_cells)
    if ok:
        ncell = dims[0] * dims[1] * dims[2]
        if ncell + 1 > cell_start.shape[0]:
            cell_start = np.zeros(2 * ncell + 1, np.int64)
        grid_build(pos, use, lo, h, dims, cell_start, cell_elems, elem_cell)
    return ok, lo, h, dims, cell_start


@njit(cache=True)
def _grow2(a, n):
    b = np.empty((max(n, 2 * a.shape[0]), a.shape[1]), a.dtype)
    b[:a.shape[0]] = a
    return b


@njit(cache=True)
def run_substeps(nsteps, step0, dt, gx, gy, gz, lin_damp, max_cells_factor, h_min, rmax_small, skin,
                 pos, vel, quat, omega, pos_o, vel_o, quat_o, omega_o,
                 radius, mass, inertia, obj, active, small, edem, kinematic, kin_body, kin_local, kin_pose,
                 ext_force, mat, pairs, intact, sp_ptr, sp_idx, sp_sign, sp_other,
                 sp_geom, sp_ends, obj_const, sp_code, fz_lo, fz_rng, sp_row, sp_stretch, sp_angle, sp_broke, w_buf,
                 frac_buf,
                 large_idx, large_kind, large_half, large_inertia,
                 poly_n, poly_d, poly_ptr, poly_verts, poly_mat, marks,
                 ev_b_int, ev_b_real, ev_f_int, ev_f_real, verify_lists,
                 lists_i, lists_f, counts, nbr_idx, pos_ref, disp2, use, intact_ref,
                 cell_start, cell_elems, elem_cell, nth):
    """Run up to nsteps substeps. marks: (C, n) uint8 scratch, all 0 (see nbr_build).
    sp_broke: uint8 scratch of n_springs entries padded with zeros to a multiple of 8.
    sp_row (S, 8): scratch of spring_pass's output, best 64-byte aligned (aligned_rows; the
    energy of spring s at its last step is sp_row[s, 3]).
    sp_geom (S, 4), sp_ends (S, 2) int32 and obj_const (n_objects, 4) =
    spring_constants(pairs, obj, mat, rest, rest_len) and sp_code (2 S,) int32 =
    spring_codes(sp_idx, sp_sign), made by the caller and kept between calls while
    those inputs stay the same: built here in every call they cost ~50 ms and ~225 MB
    of fresh pages at 1M elements, about one substep. So are fz_lo and fz_rng
    (fuse_plan of sp_ends), or two empty arrays (shape (0,) and (0, 2)) when fuse_plan
    says False or to run without fused_pass.
    A substep runs fused_pass (spring and element pass in one sweep) when the candidate
    rows need no refresh or rebuild before the element pass, which is most substeps of
    a settled or slowly moving scene; else spring_pass, the updates, element_pass. The
    results are the same bit for bit either way.
    Events are appended to growable buffers:
    ev_b_int (K,4) int64: spring, a, b, cause; ev_b_real (K,8): time, mid x y z, stretch,
    rotation, energy, unused; ev_f_int (L,1): element; ev_f_real (L,16): time, W_I,
    W_I/m, R_max, mass, x y z, vx vy vz, qx qy qz qw, r_dust, gs_m.
    Contact candidates: the uniform grid (cell >= element diameter + skin, 27-cell search)
    builds a candidate list of pairs closer than r_i + r_j + skin. The lists persist from
    call to call (below); they are built when there are none yet. When elements have moved
    more than skin/2 since their last build, their rows are refreshed (local_refresh) if they are at most 1/8 of the elements, else all rows are
    rebuilt; either way no contact is missed. The large-body pass searches the current grid
    with the body's radius + largest element radius + skin (an element moves less than
    skin from where the grid binned it).
    verify_lists (bool, for tests): count, every substep, by brute force, the pairs in
    contact missing from the lists (O(n^2)).
    The lists between calls (the caller keeps these arrays; all zeros: no lists yet):
    lists_i int64 (5,): valid, row width, grid dims; lists_f (6,): grid lo (m), cell size
    (m), the skin and h_min they were built with; counts (n,) int64 and nbr_idx (the rows;
    replaced by a larger array when they widen, returned), pos_ref (n, 3) and disp2 (n,)
    (where each row was built, and the displacement since), use (n,) uint8 (the elements
    listed), intact_ref (S,) uint8 (the springs intact when the call ended), and the grid
    cell_start (returned: it may grow), cell_elems, elem_cell (n,) int64. A call starts from
    them after checking what the caller may have changed since: elements listed that were
    not, or a spring made intact again, or another skin: rebuilt; springs broken since:
    their pairs appended; elements moved: disp2 from the current positions, so the usual
    refresh rules apply (radii are taken as unchanged, as EdemSim keeps them). So one
    substep per call costs what a substep in a long call costs (a full build is ~2x a
    substep).
    Kinematic EDEM bodies: kin_pose (K, 13) is advanced in place by their set velocities.
    nth: the number of threads of the spring and element passes (numba.get_num_threads()).
    Returns (status, steps_done, nb, nf, arrays..., n_rebuilds, n_refreshes, n_missed,
    n_fused (substeps run by fused_pass), nbr_idx, cell_start) with status 0 ok, 1 non-finite state."""
    n = pos.shape[0]
    if sp_broke.shape[0] % 8 != 0 or sp_broke.shape[0] < pairs.shape[0]:
        raise ValueError("run_substeps: sp_broke needs n_springs entries padded with zeros to a multiple of 8")
    if (sp_geom.shape[0] != pairs.shape[0] or sp_ends.shape[0] != pairs.shape[0]
            or obj_const.shape[0] != mat.shape[0] or sp_code.shape[0] != sp_idx.shape[0]):
        raise ValueError("run_substeps: sp_geom and sp_ends need one row per spring, obj_const one per object "
                         "(spring_constants) and sp_code one entry per CSR slot (spring_codes)")
    kin_next = np.empty_like(kin_pose)
    nb_tot = 0
    nf_tot = 0
    max_cells = max_cells_factor * n + 64
    status = 0
    done = 0
    # the candidate lists of the previous call, unless the caller changed what they rest on
    rebuild = not (lists_i[0] == 1 and lists_f[4] == skin and lists_f[5] == h_min)
    for i in range(n):
        u = 1 if (active[i] and small[i]) else 0
        if u > use[i]:       # listed now, not then (one no longer listed is skipped as inactive)
            rebuild = True
        use[i] = u
    nbr_stride = lists_i[1] if not rebuild else 17   # row width (16 + a scratch slot); widened on overflow
    if nbr_idx.shape[0] < nbr_stride * n + 1:
        nbr_idx = np.empty(nbr_stride * n + 1, np.int64)
    if cell_start.shape[0] < 65:
        cell_start = np.zeros(65, np.int64)
    lo = lists_f[0:3].copy()
    h = lists_f[3] if not rebuild else h_min
    dims = lists_i[2:5].copy()
    if not rebuild:
        for s in range(pairs.shape[0]):
            if intact[s] == intact_ref[s]:
                continue
            if intact[s]:      # bonded again: the pair must leave the rows
                rebuild = True
                break
            if not (_row_append(pairs[s, 0], pairs[s, 1], counts, nbr_stride, nbr_idx)
                    and _row_append(pairs[s, 1], pairs[s, 0], counts, nbr_stride, nbr_idx)):
                rebuild = True
                break
    half_skin2 = (0.5 * skin) ** 2
    n_moved = 0              # listed elements moved more than skin/2 (or not finite)
    if not rebuild:
        for i in range(n):   # |x - pos_ref|^2 (m^2), as the element pass leaves it
            d2 = _disp2(pos, pos_ref, i) if use[i] else 0.0
            disp2[i] = d2
            if not (d2 <= half_skin2):
                n_moved += 1
    lists_i[0] = 0           # valid again once the call ends well
    n_rebuilds = 0
    n_refreshes = 0
    n_missed = 0
    h_local = h_min + 0.5 * skin      # local_refresh widens the range by up to skin/2
    refresh2 = (REFRESH_FRACTION * 0.5 * skin) ** 2
    local_max = n // 8
    can_fuse = fz_lo.shape[0] > 0
    nchf = fz_rng.shape[0]
    if can_fuse and (fz_lo.shape[0] != nchf + 1 or nchf != (n + FUSE_ELEMENTS - 1) // FUSE_ELEMENTS
                     or fz_lo[nchf] != pairs.shape[0]):
        raise ValueError("run_substeps: fz_lo and fz_rng are not fuse_plan's for these elements and springs")
    fz_state = np.zeros(2 * nchf, np.int64)
    brk = np.zeros(n if can_fuse else 0, np.uint8)
    n_new = 0
    n_fused = 0
    for st in range(nsteps):
        t = (step0 + st) * dt
        large_ok = True
        for bb in range(large_idx.shape[0]):
            j = large_idx[bb]
            for c in range(3):
                if not np.isfinite(pos[j, c]):
                    large_ok = False
        kinematic_advance(dt, kin_pose, kin_next)
        fuse = can_fuse and large_ok and not rebuild and n_moved == 0
        if fuse:
            n_fused += 1
            # pore springs and element forces and integration in one sweep, with the
            # fracture test (eq. 3-4) on the start-of-step energies
            nb, nf, n_new = fused_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj,
                                       active, small, kinematic, kin_body, kin_local, kin_next, ext_force, mat,
                                       sp_ptr, sp_code, sp_other, sp_ends, sp_geom, obj_const, intact,
                                       sp_row, sp_stretch, sp_angle, sp_broke, counts, nbr_stride, nbr_idx,
                                       large_idx, large_kind, large_half, poly_n, poly_d, poly_ptr, poly_verts,
                                       poly_mat, pos_o, vel_o, quat_o, omega_o, pos_ref, disp2, half_skin2, edem,
                                       True, w_buf, frac_buf, fz_lo, fz_rng, fz_state, brk, nth)
        else:
            # pore springs: stretch, break, force, energy
            nb = spring_pass(pos, vel, quat, omega, sp_ends, sp_geom, obj, obj_const, intact, sp_row, sp_stretch,
                             sp_angle, sp_broke, nth)
        # springs broken by stretch/rotation: record and apply in one pass. sp_broke is
        # read 8 flags at a time (its length is padded to a multiple of 8 with zeros): a
        # byte-by-byte scan of all springs whenever one broke cost ~15 % of a step.
        if nb > 0:
            if nb_tot + nb > ev_b_int.shape[0]:
                ev_b_int = _grow2(ev_b_int, nb_tot + nb)
                ev_b_real = _grow2(ev_b_real, nb_tot + nb)
            broke_words = sp_broke.view(np.uint64)
            for wi in range(broke_words.shape[0]):
                if broke_words[wi] == 0:
                    continue
                for s in range(8 * wi, 8 * wi + 8):
                    if not sp_broke[s]:
                        continue
                    intact[s] = 0
                    a = pairs[s, 0]
                    b = pairs[s, 1]
                    # the pair may touch from now on: into both candidate rows (not needed
                    # when the rows are rebuilt before the element pass anyway)
                    if not rebuild:
                        if not (_row_append(a, b, counts, nbr_stride, nbr_idx)
                                and _row_append(b, a, counts, nbr_stride, nbr_idx)):
                            rebuild = True
                    ev_b_int[nb_tot, 0] = s
                    ev_b_int[nb_tot, 1] = a
                    ev_b_int[nb_tot, 2] = b
                    ev_b_int[nb_tot, 3] = sp_broke[s]
                    ev_b_real[nb_tot, 0] = t
                    for c in range(3):
                        ev_b_real[nb_tot, 1 + c] = 0.5 * (pos[a, c] + pos[b, c])
                    ev_b_real[nb_tot, 4] = sp_stretch[s]
                    ev_b_real[nb_tot, 5] = sp_angle[s]
                    ev_b_real[nb_tot, 6] = sp_row[s, 3]
                    ev_b_real[nb_tot, 7] = 0.0
                    nb_tot += 1
        # candidate list over active small elements (grid, 27 cells), rebuilt when needed;
        # use (the listed elements) changes only where an element fractures (below) and
        # n_moved is the element pass's count of the last substep
        if not large_ok:
            status = 1
            break
        redo = not fuse      # element pass to do: not fused, or a row overflowed above
        if n_moved > local_max:
            rebuild = True
        if n_moved > 0 and not rebuild:
            ok, lo, h, dims, cell_start = _grid(pos, use, h_local, max_cells, cell_start, cell_elems, elem_cell)
            if not ok:
                status = 1
                break
            if local_refresh(pos, radius, use, skin, refresh2, lo, h, dims, cell_start, cell_elems, sp_ptr,
                             sp_other, sp_idx, intact, marks, counts, nbr_stride, nbr_idx, disp2, pos_ref):
                n_refreshes += 1
            else:
                rebuild = True
        if rebuild:
            ok, lo, h, dims, cell_start = _grid(pos, use, h_min, max_cells, cell_start, cell_elems, elem_cell)
            if not ok:
                status = 1
                break
            while True:
                cmax = nbr_build(pos, radius, use, skin, lo, h, dims, cell_start, cell_elems, sp_ptr, sp_other,
                                 sp_idx, intact, counts, nbr_stride, nbr_idx, marks)
                if cmax < nbr_stride:
                    break
                nbr_stride = cmax + cmax // 4 + 5
                nbr_idx = np.empty(nbr_stride * n + 1, np.int64)
            for i in range(n):
                for c in range(3):
                    pos_ref[i, c] = pos[i, c]
            rebuild = False
            n_rebuilds += 1
            redo = True
        if verify_lists:
            n_missed += verify_candidates(pos, radius, use, sp_ptr, sp_other, sp_idx, intact, counts, nbr_stride,
                                          nbr_idx)
        # element forces and integration; fracture test (eq. 3-4) on the start-of-step energies
        detect = True
        while True:
            if redo:
                nf, n_new = element_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj,
                                         active, small, kinematic, kin_body, kin_local, kin_next, ext_force, mat,
                                         sp_ptr, sp_code, sp_row, counts, nbr_stride, nbr_idx, large_idx, large_kind,
                                         large_half, poly_n, poly_d, poly_ptr, poly_verts, poly_mat, pos_o, vel_o,
                                         quat_o, omega_o, pos_ref, disp2, half_skin2, edem, detect, w_buf, frac_buf,
                                         nth)
            redo = True
            if nf == 0:
                break
            # elements fracture: record them, remove them and their springs, and do the
            # pass again (rare: a step is integrated twice only when an element leaves)
            if nf_tot + nf > ev_f_int.shape[0]:
                ev_f_int = _grow2(ev_f_int, nf_tot + nf)
                ev_f_real = _grow2(ev_f_real, nf_tot + nf)
            for i in range(n):
                if frac_buf[i]:
                    o = obj[i]
                    w = w_buf[i]
                    wm = w / mass[i]
                    ev_f_int[nf_tot, 0] = i
                    ev_f_real[nf_tot, 0] = t
                    ev_f_real[nf_tot, 1] = w
                    ev_f_real[nf_tot, 2] = wm
                    ev_f_real[nf_tot, 3] = (mat[o, C_B] / wm) ** 2
                    ev_f_real[nf_tot, 4] = mass[i]
                    for c in range(3):
                        ev_f_real[nf_tot, 5 + c] = pos[i, c]
                        ev_f_real[nf_tot, 8 + c] = vel[i, c]
                    for c in range(4):
                        ev_f_real[nf_tot, 11 + c] = quat[i, c]
                    ev_f_real[nf_tot, 15] = mat[o, R_DUST]
                    nf_tot += 1
            # apply: springs of fractured elements (those broken by stretch/rotation are done)
            for i in range(n):
                if frac_buf[i]:
                    active[i] = 0
                    use[i] = 0
                    for q in range(sp_ptr[i], sp_ptr[i + 1]):
                        s = sp_idx[q]
                        if intact[s]:
                            intact[s] = 0
                            for c in range(3):     # force and torque (the energy is kept)
                                sp_row[s, c] = 0.0
                                sp_row[s, 4 + c] = 0.0
                            if nb_tot + 1 > ev_b_int.shape[0]:
                                ev_b_int = _grow2(ev_b_int, nb_tot + 1)
                                ev_b_real = _grow2(ev_b_real, nb_tot + 1)
                            a = pairs[s, 0]
                            b = pairs[s, 1]
                            ev_b_int[nb_tot, 0] = s
                            ev_b_int[nb_tot, 1] = a
                            ev_b_int[nb_tot, 2] = b
                            ev_b_int[nb_tot, 3] = 3
                            ev_b_real[nb_tot, 0] = t
                            for c in range(3):
                                ev_b_real[nb_tot, 1 + c] = 0.5 * (pos[a, c] + pos[b, c])
                            kp = mat[obj[a], K_P]
                            es = sp_row[s, 3]
                            ev_b_real[nb_tot, 4] = np.sqrt(2.0 * es / kp) if kp > 0 else 0.0
                            dq = abs(quat[a, 0] * quat[b, 0] + quat[a, 1] * quat[b, 1] + quat[a, 2] * quat[b, 2]
                                     + quat[a, 3] * quat[b, 3])
                            ev_b_real[nb_tot, 5] = 2.0 * np.arccos(min(dq, 1.0))
                            ev_b_real[nb_tot, 6] = es
                            ev_b_real[nb_tot, 7] = 0.0
                            nb_tot += 1
            detect = False
        n_moved = n_new
        large_pass(dt, gx, gy, gz, lin_damp, pos, vel, quat, omega, radius, mass, inertia, obj, active, small,
                   kinematic, mat, lo, h, dims, cell_start, cell_elems, rmax_small + skin,
                   large_idx, large_kind, large_half, large_inertia,
                   poly_n, poly_d, poly_ptr, poly_verts, poly_mat, pos_o, vel_o, quat_o, omega_o)
        pos, pos_o = pos_o, pos
        vel, vel_o = vel_o, vel
        quat, quat_o = quat_o, quat
        omega, omega_o = omega_o, omega
        kin_pose[:] = kin_next
        done += 1
    if status == 0 and not rebuild:
        lists_i[0] = 1
        lists_i[1] = nbr_stride
        for c in range(3):
            lists_i[2 + c] = dims[c]
            lists_f[c] = lo[c]
        lists_f[3] = h
        lists_f[4] = skin
        lists_f[5] = h_min
        for s in range(pairs.shape[0]):
            intact_ref[s] = intact[s]
    return (status, done, nb_tot, nf_tot, pos, vel, quat, omega, pos_o, vel_o, quat_o, omega_o,
            ev_b_int, ev_b_real, ev_f_int, ev_f_real, n_rebuilds, n_refreshes, n_missed, n_fused, nbr_idx, cell_start)
