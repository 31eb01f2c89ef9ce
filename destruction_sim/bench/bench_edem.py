"""EDEM benchmark: element-substeps per second and memory per element.

    .venv/bin/python -m destruction_sim.bench.bench_edem                 # 128 .. 2048, 16k, 128k, 1M
    .venv/bin/python -m destruction_sim.bench.bench_edem --max-n 200000  # skip 1M
    .venv/bin/python -m destruction_sim.bench.bench_edem --yade          # also the Yade comparison (needs `yade`)

Sizes 128..2048: a concrete slab of N elements (r = 0.017 m, the paper's wall proportions,
packed by packing.fill) standing on the floor under gravity. 16k / 128k / 1M: copies of
the packed 2048-element wall side by side on the floor, as one object (the same
per-element structure, so the cost per element-substep can be compared across sizes).
Timed over a fixed number of substeps after a 5-substep warm-up (numba compilation
excluded; the warm-up time is reported as "first_call"). memory/element counts the
element state, springs, CSR, the candidate lists and grid kept between calls and the scratch
arrays (EdemSim.memory_bytes). Threads: numba's default (all cores) and 1.

--yade: the 2048-element wall_ball scene (wall + rigid ball at 20 m/s, impact included)
for the same number of substeps, same dt and the same sphere positions, in our code and
in Yade (yade_wall.py here, Yade's bonded-sphere law) on this machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from destruction_sim.core import packing, params, scene
from destruction_sim.core.edem.sim import EdemSim
from destruction_sim.core.packing import PackResult
from destruction_sim.core.shapes import Box

R = 0.017
DT = 1.0 / 30000.0
WALL_VOL_PER_ELEMENT = 1.0 * 1.0 * 0.08 / 2048  # m^3


def slab(n, seed=1):
    """Box of the wall's thickness and element density holding n elements."""
    side = np.sqrt(n * WALL_VOL_PER_ELEMENT / 0.08)
    shape = Box([0, 0, side / 2], [side / 2, 0.04, side / 2])
    return shape, packing.fill(shape, n, R, seed=seed)


def tiled(n_copies, base_shape, base):
    """n_copies of a packed wall side by side (x, y grid) on the floor, one object."""
    nx = int(np.ceil(np.sqrt(n_copies)))
    pos, spr = [], []
    m = len(base.positions)
    for c in range(n_copies):
        off = np.array([(c % nx) * 1.1, (c // nx) * 0.2, 0.0])
        pos.append(base.positions + off)
        spr.append(base.springs + c * m)
    lo, hi = base_shape.bounds()
    he = (hi - lo) / 2
    # a box of the same total volume gives the same element mass as the single wall
    shape = Box([0, 0, he[2]], [he[0] * n_copies, he[1], he[2]])
    return shape, PackResult(np.concatenate(pos), np.concatenate(spr), R, dict(base.stats))


def make_sim(shape, pr):
    sim = EdemSim(dt=DT)
    sim.add_floor(0.0, half_size=60.0)
    sim.add_edem_object("slab", shape, pr, params.make_material("concrete"))
    sim.freeze_initial()
    return sim


def time_sim(sim, steps):
    """(element-substeps/s, first call s incl. compilation, steps) over ``steps`` substeps
    run in one call (the candidate lists, built in the warm-up, persist into it)."""
    t = time.perf_counter()
    sim._run(5)  # warm-up (and compile on the first call)
    first = time.perf_counter() - t
    n = sim.state.n_elements
    t = time.perf_counter()
    sim._run(steps)
    el = time.perf_counter() - t
    return n * steps / el, first, steps


def run_sizes(max_n, threads_list):
    base_shape, base = slab(2048)  # (runs parallel kernels: initialises the threading layer)
    print(f"# dt = {DT:.4g} s, threading layer {numba.threading_layer()}, "
          f"threads available: {numba.config.NUMBA_NUM_THREADS}", flush=True)
    rows = []
    sizes = [128, 256, 512, 1024, 2048, 16384, 131072, 1048576]
    for n in sizes:
        if n > max_n:
            continue
        if n <= 2048:
            shape, pr = (base_shape, base) if n == 2048 else slab(n)
        else:
            shape, pr = tiled(n // 2048, base_shape, base)
        sim = make_sim(shape, pr)
        for th in threads_list:
            numba.set_num_threads(th)
            sim.threads = th   # EdemSim sets numba's thread count from this on every call
            rate, first, steps = time_sim(sim, max(20, min(3000, int(3e7 / n))))
            mem = sim.memory_bytes() / sim.state.n_elements   # after a run: the spring tables are made in it
            rows.append((n, th, rate, first, mem))
            print(f"N={sim.state.n_elements:8d} threads={th} element-substeps/s={rate / 1e6:8.2f} M "
                  f"ns/element-substep={1e9 / rate * th:7.1f} (x threads) steps={steps} first_call={first:6.2f} s "
                  f"memory/element={mem:6.0f} B", flush=True)
        del sim
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return rows


def run_yade_comparison(threads, steps=2000):
    """wall_ball (impact) and the same wall standing without the ball, ours vs Yade."""
    numba.set_num_threads(threads)
    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "yade_wall.py")
    for ball in (True, False):
        sim = scene.load("wall_ball")
        sim.threads = threads   # (its default, auto, is 1 thread on fewer than 4 cores)
        n = sim.object_elements(0).stop
        dt = sim.dt
        with tempfile.TemporaryDirectory() as d:
            p = os.path.join(d, "wall.txt")
            np.savetxt(p, np.c_[sim.state.pos[:n], sim.state.radius[:n]])
            pp = os.path.join(d, "pairs.txt")   # Yade bonds exactly our springs: same network
            np.savetxt(pp, sim.state.pairs[(sim.state.pairs < n).all(axis=1)], fmt="%d")
            if not ball:
                sim.state.pos[n] = [0.0, -50.0, 0.5]  # far away: no impact
                sim.state.vel[n] = 0.0
            sim._run(5)  # compile / warm up
            t = time.perf_counter()
            sim._run(steps)
            el = time.perf_counter() - t
            ours = n * steps / el
            tag = "wall_ball" if ball else "wall_standing"
            print(f"OURS threads={threads} {tag} elements={n} steps={steps} dt={dt:.4g} seconds={el:.3f} "
                  f"element_steps_per_s={ours:.1f} springs_broken={sim.springs_broken}", flush=True)
            try:
                out = subprocess.run(["yade", "-n", "-j", str(threads), "-x", script, p, str(steps), repr(dt)]
                                     + ([] if ball else ["noball"]) + [f"pairs={pp}"],
                                     capture_output=True, text=True, timeout=1800)
            except FileNotFoundError:
                print("YADE not installed (apt-get install yade)")
                return
            line = [x for x in out.stdout.splitlines() if x.startswith("YADE")]
            if not line:
                print("YADE failed:", out.stdout[-2000:], out.stderr[-2000:])
                continue
            yr = float(line[0].split("element_steps_per_s=")[1])
            print(f"{line[0]} threads={threads} {tag}")
            print(f"RATIO {tag} ours/yade = {ours / yr:.1f}x", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-n", type=int, default=1 << 20, help="largest element count (default 1M)")
    ap.add_argument("--yade", action="store_true", help="also run the Yade comparison on wall_ball")
    ap.add_argument("--no-sizes", action="store_true", help="skip the size sweep")
    ap.add_argument("--threads", default="all,1", help="comma list of thread counts ('all' = default)")
    a = ap.parse_args()
    th = [numba.config.NUMBA_NUM_THREADS if t == "all" else int(t) for t in a.threads.split(",")]
    if not a.no_sizes:
        run_sizes(a.max_n, th)
    if a.yade:
        for t in th:
            run_yade_comparison(t)


if __name__ == "__main__":
    main()
