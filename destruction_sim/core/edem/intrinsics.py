"""All the LLVM IR of the EDEM kernels, written through ``numba.extending.intrinsic``.

Why it exists: numba's scalar code left three loops slow, and LLVM does not vectorise
them itself (numba keeps LLVM's SLP vectoriser off, after miscompilations, and the loop
vectoriser cannot handle their indexed loads or branches). The vector intrinsics do four
lanes at a time (<4 x double>: one AVX register, two SSE registers without AVX), with the
same operations in the same order as the scalar reference of each, so their results are
the reference's bit for bit (test/core/test_edem_reference.py). The other intrinsics give
the scheduler and the passes what numba has no call for.

What each computes:

- ``_prefetch(arr, idx)``: a read hint (llvm.prefetch) for arr[idx]; no effect on results.
- ``_fetch_add(arr, idx, val)``: atomic arr[idx] += val (int64), returns the old value
  (the scheduler's chunk counters).
- ``_load_acquire`` / ``_store_release``: int64 load / store with acquire / release
  ordering (fused_pass hands spring rows from thread to thread with them).
- ``fma(x, y, z)``: x * y + z rounded once (llvm.fma.f64); the scalar pore-spring law
  (laws.spring_row1) uses it where ``_spring_rows4`` fuses, so the two round alike.
- ``_spring_rows4``: laws.spring_row1 for four springs, one per lane.
- ``_gather_rows``: an element's sum over its CSR slots of the spring rows (force with
  the sign of the element's end, energy, torque): laws.gather_rows1 in two vectors.
- ``_integrate4``: laws._integrate1 (the semi-implicit Euler step) for four
  consecutive elements, leaving to the scalar code the lanes off its common path.

Conventions as in the kernels: float64 throughout, C-contiguous arrays (each intrinsic
returns None, i.e. does not type, for any other layout).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


# ------------------------------------------------------------------ memory and atomics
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


# ------------------------------------------------------------------ scalar fused multiply-add
@intrinsic
def fma(typingctx, x, y, z):
    """x * y + z rounded once (llvm.fma.f64), float64 only: where laws.spring_row1 fuses
    a product and a sum as _spring_rows4 does (_vfma), so that the two round alike."""
    if not all(t == types.float64 for t in (x, y, z)):
        return None
    sig = types.float64(x, y, z)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
        return builder.call(fn, list(args))
    return sig, codegen


# ------------------------------------------------------------------ 4-wide vector intrinsics
# (see the module docstring). The kernels that call these are cached on disk under a
# stamp of all EDEM sources (numba_setup.py), so an edit here recompiles them.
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
    fused (fma(a_i, b_j, -(a_j b_i))), as laws._cross_fma rounds it."""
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
    order as laws.gather_rows1, so bit for bit the same sums; column 7 is read and
    dropped. sp_row: C (S, >= 8) float64; sp_code: C int32."""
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
    a, 3 the spring's share of W_I (laws.spring_energy_sample of the energy column 7 held
    and the energy now), 4-6 the torque, 7 the energy now; all 0 for a spring not intact,
    force and torque 0 for one that breaks. Returns (break mask: bit k set when spring s0 + k is
    intact and |dx|^2 > geom[s, 3] or the aligned q_a . q_b < obj_const[o, 2], o = obj[a]),
    (|dx|^2 per lane), (q_a . q_b, sign-aligned, per lane)). Each element row is read
    once per lane and the four rows transposed to one vector per component, so the
    ~80 floating-point operations of a spring serve four springs. Lanes past nv repeat
    spring s0 + nv - 1 and store nothing. Every product and sum is rounded as in
    laws.spring_row1, the scalar law (fma where it fuses). Arrays (spring_constants): C-contiguous, float64 pos, vel,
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
        # the share of W_I: sqrt(e_last e) from the energy of the last substep (column 7;
        # negative: none, then e), as laws.spring_energy_sample (sqrt rounds correctly in both)
        e_last = ir.Constant(_V4, ir.Undefined)
        for k in range(4):
            p7 = b.gep(b.bitcast(b.gep(_row_ptr(b, arow, sp[k]), [_c64(1)]), _D.as_pointer()), [_c64(3)])
            e_last = b.insert_element(e_last, b.load(p7), _c32(k))
        vsqrt = cgutils.get_or_insert_function(b.module, ir.FunctionType(_V4, [_V4]), "llvm.sqrt.v4f64")
        share = b.select(b.fcmp_ordered("<", e_last, zero), e, b.call(vsqrt, [b.fmul(e_last, e)]))
        out0 = _transpose4(b, [fx, fy, fz, b.select(ok, share, zero)], 4)
        out1 = _transpose4(b, [tx, ty, tz, b.select(ok, e, zero)], 4)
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
