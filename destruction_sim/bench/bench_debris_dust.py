"""Step-time benchmark of the dust grid (32^3, 64^3, 128^3) and debris (1e4, 1e6 particles),
plus the one-off Voronoi cell computation for the paper's 2048-element wall.

Usage: python -m destruction_sim.bench.bench_debris_dust [--steps N] [--repeats R] [--threads 1,2]
       [--dust-only] [--json out.json]
Dust: median step time of N steps after a 3-step warm-up (numba compile excluded), the
median over R repeats (each a fresh sim), with the projection residual (max |div| * dt after
the projection, the fraction of a cell volume created per step) and max |div| * h / max |u|
(the divergence against the velocity / cell scale), the flux substeps of the density, and
per-kernel times and shares of a 64^3 step (each kernel call timed on its own, in a separate
run, so the timed runs carry no wrapper) for each thread count.  Prints the load average
(``os.getloadavg``) next to each figure: the timings are only as good as the machine is idle.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numba
import numpy as np

from destruction_sim.core.cells import compute_cells
from destruction_sim.core.debris import DebrisParams, DebrisSim
from destruction_sim.core.dust import DustParams, DustSim, Grid
from destruction_sim.core.dust import kernels as K
from destruction_sim.core.dust import sim as S

DT = 1 / 60          # s, step
N_SOURCES = 200      # dust sources injected once, 1e-4 kg each, velocities N(0, 3 m/s)


def _load():
    return os.getloadavg()[0]


def make_dust(n, detail, advection="semi_lagrangian", **kw):
    g = Grid.fit_to_scene((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), resolution=n, margin=0.0, floor_z=0.0)
    sim = DustSim(g, DustParams(boundary="open", detail=detail, advection=advection, **kw))
    rng = np.random.default_rng(0)
    sim.add_sources(rng.uniform((-0.3, -0.05, 0.1), (0.3, 0.05, 0.9), (N_SOURCES, 3)),
                    rng.normal(size=(N_SOURCES, 3)) * 3.0, np.full(N_SOURCES, 1e-4))
    return sim


def bench_dust(n, steps, detail, advection="semi_lagrangian", **kw):
    sim = make_dust(n, detail, advection, **kw)
    for _ in range(3):
        sim.step(DT)
    ts, parts, rel, subs = [], [], [], []
    load0 = _load()
    for _ in range(steps):
        t = time.perf_counter()
        sim.step(DT)
        ts.append(time.perf_counter() - t)
        parts.append(sim.timings)
        vmax = max(float(np.abs(a).max()) for a in (sim.u, sim.v, sim.w))
        rel.append(sim.max_divergence * sim.grid.cell_size / vmax if vmax > 0 else 0.0)
        subs.append(sim.flux_substeps)
    part_med = {key: float(np.median([p[key] for p in parts])) * 1e3 for key in parts[0]}
    return {"n": n, "detail": detail, "advection": advection, "options": kw,
            "median_ms": float(np.median(ts)) * 1e3, "min_ms": float(np.min(ts)) * 1e3,
            "max_divergence": sim.max_divergence, "residual": sim.residual,
            "div_rel_median": float(np.median(rel)), "div_rel_max": float(np.max(rel)),
            "flux_substeps_median": float(np.median(subs)), "parts_ms": part_med,
            "load": [load0, _load()]}


def bench_dust_repeated(n, steps, detail, repeats, **kw):
    """bench_dust ``repeats`` times (fresh sims); the median of the medians, and all of them."""
    runs = [bench_dust(n, steps, detail, **kw) for _ in range(repeats)]
    med = float(np.median([r["median_ms"] for r in runs]))
    out = dict(runs[0])
    out.update(median_ms=med, runs_ms=[r["median_ms"] for r in runs], min_ms=min(r["min_ms"] for r in runs),
               load=[runs[0]["load"][0], runs[-1]["load"][1]])
    return out


def kernel_profile(n, steps, detail=True, **kw):
    """Per-kernel time of one step (ms, median over the steps): every kernels.* call and the
    pocketfft transforms wrapped with a timer (a separate run: the wrappers cost ~us each)."""

    acc = {}
    saved = {}

    def wrap(mod, name):
        f = getattr(mod, name)
        saved[(mod, name)] = f

        def g(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t
            return r
        setattr(mod, name, g)

    names = [nm for nm, obj in vars(K).items() if callable(obj) and hasattr(obj, "py_func")]
    for nm in names:
        wrap(K, nm)
    for nm in ("_fwd", "_inv"):
        wrap(S, nm)
    try:
        sim = make_dust(n, detail, **kw)
        for _ in range(3):
            sim.step(DT)
        per = []
        tot = []
        for _ in range(steps):
            acc.clear()
            t = time.perf_counter()
            sim.step(DT)
            tot.append(time.perf_counter() - t)
            per.append(dict(acc))
    finally:
        for (mod, nm), f in saved.items():
            setattr(mod, nm, f)
    keys = sorted({k for p in per for k in p})
    med = {k: float(np.median([p.get(k, 0.0) for p in per])) * 1e3 for k in keys}
    step_ms = float(np.median(tot)) * 1e3
    return {"n": n, "detail": detail, "step_ms": step_ms, "kernels_ms": med,
            "kernel_sum_ms": sum(med.values()), "load": _load()}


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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="", help="comma list of numba thread counts (default: numba's)")
    ap.add_argument("--dust-only", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    threads = [int(x) for x in args.threads.split(",") if x] or [numba.get_num_threads()]
    out = {"cpu_count": os.cpu_count(), "dust": [], "debris": [], "profiles": []}
    print(f"cpus {out['cpu_count']}, numba threads {threads}, load {_load():.2f}")
    for th in threads:
        numba.set_num_threads(th)
        for n in (32, 64, 128):
            for detail in (False, True):
                steps = args.steps if n < 128 else max(5, args.steps // 4)
                r = bench_dust_repeated(n, steps, detail, args.repeats)
                r["threads"] = th
                out["dust"].append(r)
                print(f"dust {n}^3 detail={detail} threads {th}: median {r['median_ms']:.2f} ms "
                      f"(repeats {', '.join(f'{x:.2f}' for x in r['runs_ms'])}; min {r['min_ms']:.2f}), "
                      f"residual {r['residual']:.2e}, max|div| h/max|u| {r['div_rel_median']:.1e} "
                      f"(max {r['div_rel_max']:.1e}), flux substeps {r['flux_substeps_median']:.0f}, "
                      f"load {r['load'][0]:.2f}-{r['load'][1]:.2f}", flush=True)
        for label, kw in (("detail RK2 backtrace", dict(detail_backtrace="rk2")),
                          ("maccormack", dict(advection="maccormack")),
                          ("semi-Lagrangian density", dict(density_advection="semi_lagrangian")),
                          ("pressure fft3", dict(pressure_solver="fft3")),
                          ("x/y pocketfft", dict(dense_transform_max=0))):
            r = bench_dust_repeated(64, args.steps, True, args.repeats, **kw)
            r["threads"] = th
            out["dust"].append(r)
            print(f"dust 64^3 detail=True {label} threads {th}: median {r['median_ms']:.2f} ms, "
                  f"residual {r['residual']:.2e}, max|div| h/max|u| {r['div_rel_median']:.1e}, "
                  f"load {r['load'][0]:.2f}-{r['load'][1]:.2f}", flush=True)
        for detail in (True, False):
            p = kernel_profile(64, args.steps, detail)
            p["threads"] = th
            out["profiles"].append(p)
            print(f"per-kernel 64^3 detail={detail} threads {th}: step {p['step_ms']:.2f} ms "
                  f"(kernels {p['kernel_sum_ms']:.2f} ms), load {p['load']:.2f}")
            for k, v in sorted(p["kernels_ms"].items(), key=lambda x: -x[1]):
                print(f"    {k:24s} {v:7.3f} ms  {100 * v / p['kernel_sum_ms']:5.1f} %")
    if not args.dust_only:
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
