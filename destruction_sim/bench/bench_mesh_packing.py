"""Time to turn a user's model file into a packed, bonded EDEM object: load (trimesh),
weld, checks (incl. self-intersection), pack, relax, springs; per phase.

Usage: NUMBA_NUM_THREADS=1 python -m destruction_sim.bench.bench_mesh_packing [--elements 2048] [--repeats 3]
Models (generated, written as binary STL triangle soup so that welding has work to do):
a torus of 5.7k and 102k triangles, and a non-convex union (sphere + box + cylinder,
manifold3d) of 87.5k triangles. Numba compilation is excluded by a warm-up on a small
model; the load average is printed next to the figures (they are only as good as the
machine is idle; with one thread the CPU time is close to what an idle core takes).
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import tempfile
import time

import manifold3d as m3
import numpy as np

from destruction_sim.core import packing
from destruction_sim.core.shapes import TriangleMesh


def _np(man):
    m = man.to_mesh64()
    return np.asarray(m.vert_properties)[:, :3].copy(), np.asarray(m.tri_verts).astype(np.int64)


def torus(u, v, big=0.4, small=0.15):

    cs = m3.CrossSection.circle(small, v).translate((big, 0.0))
    return _np(m3.Manifold.revolve(cs, u))


def union(seg):

    s = m3.Manifold.sphere(0.35, seg)
    b = m3.Manifold.cube([0.5, 0.5, 0.5], True).translate([0.3, 0.0, 0.0])
    c = m3.Manifold.cylinder(0.9, 0.12, 0.12, seg).translate([0.0, 0.0, -0.45])
    return _np(s + b + c)


def write_stl(path, v, t):
    tri = v[t].astype("<f4")
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tri
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(t)))
        f.write(rec.tobytes())


def run(path, elements, seed=0):
    """(load s, pack s, load CPU s, pack CPU s, PackResult)."""
    t0, c0 = time.perf_counter(), time.process_time()
    m = TriangleMesh.from_file(path)
    t1, c1 = time.perf_counter(), time.process_time()
    n, r = packing.element_size(m, elements, 0)
    pr = packing.fill(m, n, r, seed)
    packing.check_solid(pr)
    t2, c2 = time.perf_counter(), time.process_time()
    return t1 - t0, t2 - t1, c1 - c0, c2 - c1, pr


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--elements", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    models = {"torus-5.7k": torus(75, 38), "torus-102k": torus(320, 160), "union-88k": union(470)}
    with tempfile.TemporaryDirectory() as d:
        warm = os.path.join(d, "warm.stl")
        write_stl(warm, *torus(24, 12))
        run(warm, 200)
        for name, (v, t) in models.items():
            p = os.path.join(d, name + ".stl")
            write_stl(p, v, t)
            rows = [run(p, a.elements, seed=k) for k in range(a.repeats)]
            ld, pk, cl, cp = (np.median([x[k] for x in rows]) for k in range(4))
            st = rows[0][4].stats
            print(f"{name:11s} {len(t):7d} triangles  {a.elements} elements: load+weld+checks {ld:5.2f} s, "
                  f"pack+relax+springs {pk:5.2f} s, total {ld + pk:5.2f} s wall, {cl + cp:5.2f} s CPU "
                  f"(median of {a.repeats}); "
                  f"{st['relax_iterations']} iterations ({st['stop_reason']}), {st['springs_per_element']:.1f} "
                  f"springs/element, max overlap {st['max_overlap_rel']:.3f} r; load avg "
                  f"{os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
