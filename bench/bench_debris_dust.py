"""Step-time benchmark of the dust grid (32^3, 64^3, 128^3) and debris (1e4, 1e6 particles),
plus the one-off Voronoi cell computation for the paper's 2048-element wall.

Usage: python bench/bench_debris_dust.py [--steps N] [--no-detail] [--json out.json]
Prints median / min step times after a warm-up (numba compile excluded), the
projection's max divergence and residual, and the thread count numba uses.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from destruction_sim.core.debris import DebrisParams, DebrisSim  # noqa: E402
from destruction_sim.core.dust import DustParams, DustSim, Grid  # noqa: E402


def bench_dust(n, steps, detail, advection="semi_lagrangian"):
    g = Grid.fit_to_scene((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), resolution=n, margin=0.0, floor_z=0.0)
    sim = DustSim(g, DustParams(boundary="open", detail=detail, advection=advection))
    rng = np.random.default_rng(0)
    k = 200
    sim.add_sources(rng.uniform((-0.3, -0.05, 0.1), (0.3, 0.05, 0.9), (k, 3)),
                    rng.normal(size=(k, 3)) * 3.0, np.full(k, 1e-4))
    for _ in range(3):
        sim.step(1 / 60)
    ts, parts = [], []
    for _ in range(steps):
        t = time.perf_counter()
        sim.step(1 / 60)
        ts.append(time.perf_counter() - t)
        parts.append(sim.timings)
    part_med = {key: float(np.median([p[key] for p in parts])) * 1e3 for key in parts[0]}
    return {"n": n, "detail": detail, "advection": advection, "median_ms": float(np.median(ts)) * 1e3,
            "min_ms": float(np.min(ts)) * 1e3, "max_divergence": sim.max_divergence,
            "residual": sim.residual, "parts_ms": part_med}


def bench_debris(n, steps):
    sim = DebrisSim(DebrisParams(max_live=n + 1))
    rng = np.random.default_rng(0)
    st = sim.state
    st.append(positions=rng.uniform((-1, -1, 0.0), (1, 1, 2.0), (n, 3)),
              velocities=rng.normal(size=(n, 3)), orientations=np.tile([0, 0, 0, 1.0], (n, 1)),
              angular_velocities=rng.normal(size=(n, 3)), sizes=np.full(n, 1e-3), masses=np.full(n, 1e-6),
              drag_linear=np.full(n, 0.03), drag_quadratic=np.full(n, 0.1), source_elements=np.zeros(n, np.int64),
              ids=np.arange(n), sleeping=np.zeros(n, np.uint8), rest_time=np.zeros(n), age=np.zeros(n))
    sim.step(1 / 60)
    ts = []
    for _ in range(steps):
        t = time.perf_counter()
        sim.step(1 / 60)
        ts.append(time.perf_counter() - t)
    return {"n": n, "median_ms": float(np.median(ts)) * 1e3, "min_ms": float(np.min(ts)) * 1e3,
            "sleeping": sim.sleeping_count}


def bench_cells(n=2048):
    from destruction_sim.core.cells import compute_cells

    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.08])
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    c = np.random.default_rng(0).uniform(lo + 0.01, hi - 0.01, (n, 3))
    out = {}
    for convex in (True, False):
        t0 = time.perf_counter()
        g = compute_cells(c, v, t, convex=convex)
        out["convex" if convex else "manifold"] = {"seconds": time.perf_counter() - t0,
                                                    "volume_error": abs(g.cell_volumes.sum() - 0.08) / 0.08}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import numba

    out = {"numba_threads": numba.get_num_threads(), "cpu_count": os.cpu_count(), "dust": [], "debris": []}
    print(f"numba threads {out['numba_threads']}, cpus {out['cpu_count']}")
    for n in (32, 64, 128):
        for detail in (False, True):
            r = bench_dust(n, args.steps if n < 128 else max(5, args.steps // 4), detail)
            out["dust"].append(r)
            parts = " ".join(f"{k}={v:.2f}" for k, v in r["parts_ms"].items())
            print(f"dust {n}^3 detail={detail}: median {r['median_ms']:.2f} ms (min {r['min_ms']:.2f}), "
                  f"max div {r['max_divergence']:.2e} 1/s, residual {r['residual']:.2e} | {parts}")
    r = bench_dust(64, args.steps, False, advection="maccormack")
    out["dust"].append(r)
    print(f"dust 64^3 maccormack: median {r['median_ms']:.2f} ms")
    for n in (10_000, 1_000_000):
        r = bench_debris(n, args.steps)
        out["debris"].append(r)
        print(f"debris {n}: median {r['median_ms']:.3f} ms (min {r['min_ms']:.3f})")
    r = bench_cells()
    out["cells_2048"] = r
    for k, x in r.items():
        print(f"cells 2048 wall ({k} path): {x['seconds']:.2f} s, volume error {x['volume_error']:.1e}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
