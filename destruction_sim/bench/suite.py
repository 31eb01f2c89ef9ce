"""``dsim bench``: every benchmark in one run -> OUT/bench.json and OUT/bench.md.

    dsim bench [--quick] [--out DIR] [--only table1,yade,scaling,graph,startup]
    python -m destruction_sim.bench.suite --quick --out DIR

``python -m destruction_sim.bench.report OUT/bench.json`` turns the result into
docs/benchmarks.md.

Sections (each one that fails records ``{"error": ...}`` in bench.json; the run goes on
and the exit status is 1):

* ``table1``: the paper's Table 1 on wall_ball, ours next to the paper's fps (docs/paper_notes.md),
  with the substeps per frame. A frame is 1/60 s of simulated time through the cores in
  this process (EDEM advance_frame -> debris spawn + 4 steps -> dust sources + step ->
  render: ``pipeline.InProcess``, the loop the nodes run, without messages). Rows vary one of: (a) the screen,
  (b) the element count (with rendering), (c) the dust grid, (d) the element count
  without rendering. The paper's (d) is read as EDEM alone ("cost roughly linear in the
  element count"), so (d) here is EDEM advance_frame alone. The element count is varied
  on wall_ball's wall (same size, element_radius = 0.017 (2048 / n)^(1/3), so the packing
  density stays the paper's). Base settings: 2048 elements, 1280x720, dust 64^3.
* ``edem_vs_yade``: wall_ball (wall + rigid ball, impact included) for the same number
  of substeps and dt, same spheres, in EdemSim and in Yade (``yade_wall.py`` here, its
  bonded-sphere law), single- and two-thread; the bond counts of both are reported.
  Top-level keys are the single-thread wall_ball case; ``runs`` holds every case.
* ``edem``: ``element_steps_per_s["2048"]``: the standing 2048-element wall (scaling).
* ``scaling``: EDEM (``bench_edem`` slab / tiled walls) and debris particles at
  2k .. 1M: ns per element-substep (per particle-step), memory per element (peak RSS
  growth, VmHWM reset through /proc/self/clear_refs, and EdemSim.memory_bytes); dust
  32^3 .. 128^3 step times (``bench_debris_dust``). EDEM's 2048 runs again after
  the largest size, then the largest and 2048 in turn (SCALING_TURNS more rounds):
  ``edem_cost_ratio_largest_to_2k`` is the median over the largest size's runs
  (``edem_largest_runs``) of each against the mean of the 2048 runs (``edem_2k_runs``)
  just before and after it, ``edem_cost_ratios_largest_to_2k`` those ratios;
  ``edem_2k_drift`` is the 2048 run after the sizes over the first (how much the
  machine's speed moved).
* ``graph``: wall_ball at 640x360 (the render node's default) through ``dsim run`` vs
  the same loop in one process; ElementStates transport (``bench_transport``);
  the recorder's write rate (bag bytes and messages over the run's frame wall time).
* ``startup``: ``dsim run wall_ball --frames 1``: time to the first frame published by
  edem_node (the summary's time_to_first_frame_s) and to the whole run's end (every
  node has taken the frame), cold (NUMBA_CACHE_DIR = a fresh empty folder) and warm.

Figures are medians over several runs after a warm-up; the warm-up (numba compile or
cache load) is reported separately as ``first_call_s``. ``--quick`` runs every section
at its smallest size (few frames, 320x180, dust 16^3) to check the harness, not to
measure. It is not under 90 s: packing the 2048-element wall once (~23 s, shared by every
section), a 3-frame node graph, and above all the cold start (edem_node compiling with an
empty numba cache, ~60 s) make it ~4-6 min on a 2-core VM. Anything that starts ROS nodes
must run in a private network namespace:
    unshare -n -- bash -c 'ip link set lo up && ROS_DOMAIN_ID=91 dsim bench --quick'
"""
from __future__ import annotations

import argparse
import copy
import ctypes
import gc
import json
import math
import dataclasses
import os
import pickle
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numba
import numpy as np
from ament_index_python.packages import PackageNotFoundError, get_package_prefix

from destruction_sim.core import outcome, scene
from destruction_sim.core.packing import PackResult
from destruction_sim.core.scene import make_shape
from destruction_sim.pipeline import InProcess
from destruction_sim.render.renderer import RenderParams

from . import (OPTIONAL_SECTIONS, SECTIONS, add_arguments, bench_activity, bench_debris_dust, bench_edem,
               bench_outcome, bench_transport)
from .report import markdown

YADE_SCRIPT = Path(__file__).with_name("yade_wall.py")   # run by yade, never imported
R_PAPER, N_PAPER = 0.017, 2048

# The paper's Table 1 (fps; Core 2 X6800 2.93 GHz, GeForce 8800 GTX), docs/paper_notes.md
PAPER = {
    "a": {"320x180": 9.0, "640x360": 8.9, "960x540": 8.9, "1280x720": 8.8},
    "b": {128: 11.0, 256: 10.7, 512: 10.7, 1024: 10.6, 2048: 8.8},
    "c": {8: 9.1, 16: 9.1, 32: 9.0, 64: 8.8},
    "d": {128: 320.0, 256: 160.0, 512: 75.0, 1024: 30.0, 2048: 9.0},
}
SCALING_TURNS = 2     # scaling: extra rounds of (largest size, 2048) after the sweep


def _median(xs):
    return float(statistics.median(xs))


# ----------------------------------------------------------------------------- memory
def _proc_status_kb(key):
    with open("/proc/self/status") as f:
        for ln in f:
            if ln.startswith(key + ":"):
                return int(ln.split()[1])
    raise KeyError(key)


def _reset_peak_rss():
    """Reset VmHWM to the current RSS (Linux >= 4.0); returns the RSS in bytes. Freed heap
    pages go back to the system first (glibc malloc_trim): left resident, they took the
    2048-element objects' allocations without any growth (0 B/element reported)."""
    gc.collect()
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):    # not glibc: growth may then be under-counted
        pass
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return _proc_status_kb("VmRSS") * 1024


def _peak_rss():
    return _proc_status_kb("VmHWM") * 1024


# ----------------------------------------------------------------------------- machine
def machine_info():
    cpu = platform.processor() or "?"
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {"cpu": cpu, "cores": os.cpu_count(), "load_1min_at_start": load,
            "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()), "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__, "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "platform": platform.platform()}


# ----------------------------------------------------------------------------- the cores in one process
def wall_ball_config(elements=N_PAPER):
    """wall_ball's SceneConfig with ``elements`` in the wall, same wall size and packing density."""
    cfg = scene.load_scene_file(scene.scene_path("wall_ball"))
    wall = next(o for o in cfg.objects if o.name == "wall")
    wall.elements = int(elements)
    # the paper's density; capped below the half thickness (0.04 m): at 128 elements the
    # scaled radius (0.043 m) would not fit, so that row's wall is packed a little looser
    half_thickness = 0.5 * min(wall.size)
    wall.element_radius = min(R_PAPER * (N_PAPER / float(elements)) ** (1.0 / 3.0), 0.9 * half_thickness)
    cfg.dt_policy = "substep"   # smaller elements may need a smaller dt: the frame split shows it
    return cfg


def make_pipeline(sim, width=640, height=360, dust_n=64, render=True, debris=True, dust=True) -> InProcess:
    """The nodes' frame loop in one process (``pipeline.InProcess``, the coupling debris_node runs)
    around a built scene, with the screen and dust grid as parameters."""
    return InProcess.from_sim(sim, width if render else 0, height if render else 0, dust_resolution=dust_n,
                              debris=debris, dust=dust)


def timed_frame(p: InProcess, previous=None, previous_first=False) -> dict:
    """One frame; returns {part: seconds} with 'total'. With ``previous`` (a second renderer of
    the pipeline, p.another_renderer) the frame is drawn by it too, before or after the pipeline's
    own renderer (``previous_first``): 'render_previous', and 'total_previous' = the frame with it
    in place of the pipeline's renderer."""
    t = {}
    t0 = time.perf_counter()
    ev = p.step_edem()
    t1 = time.perf_counter()
    t["edem"] = t1 - t0
    p.step_debris(ev)
    t2 = time.perf_counter()
    t["debris"] = t2 - t1
    p.step_dust()
    t3 = time.perf_counter()
    t["dust"] = t3 - t2
    draws = [("render", None)] if p.renderer is not None else []
    if previous is not None:
        draws.insert(0 if previous_first else 1, ("render_previous", previous))
    t["render"] = 0.0
    for name, r in draws:
        ta = time.perf_counter()
        p.render(r)
        t[name] = time.perf_counter() - ta
    t["total"] = t3 - t0 + t["render"]
    if previous is not None:
        t["total_previous"] = t3 - t0 + t["render_previous"]
    return t


def run_frames(pipe, frames, previous=None):
    """First frame (compile / cache load, scene start) apart, then the median of ``frames``; with
    ``previous`` (a second renderer) each frame drawn by both, which goes first alternating."""
    first = timed_frame(pipe, previous)["total"]
    ts = [timed_frame(pipe, previous, previous_first=k % 2 == 1) for k in range(frames)]
    med = {k: _median([x[k] for x in ts]) for k in ts[0]}
    out = {"fps": 1.0 / med["total"], "ms_per_frame": med["total"] * 1e3,
           "parts_ms": {k: v * 1e3 for k, v in med.items() if not k.startswith("total")},
           "mean_ms_per_frame": float(np.mean([x["total"] for x in ts])) * 1e3,
           "first_call_s": first, "frames": frames}
    if previous is not None:
        out["fps_previous_renderer"] = 1.0 / med["total_previous"]
    return out


class _Scenes:
    """Built wall_ball scenes by element count (packing once per run: 2048 elements take ~23 s
    here; a deep copy per use)."""

    def __init__(self):
        self._built = {}

    def get(self, n):
        if n not in self._built:
            t = time.perf_counter()
            sim = scene.build(wall_ball_config(n))
            self._built[n] = (sim, time.perf_counter() - t)
        return copy.deepcopy(self._built[n][0]), self._built[n][1]

    def wall_packing(self, n=N_PAPER):
        """(Box, PackResult) of the wall: bench_edem.slab(2048) is this very box, radius and seed."""
        self.get(n)
        sim = self._built[n][0]
        wall = next(o for o in sim.scene.objects if o.name == "wall")
        k = sim.object_elements(0).stop
        return make_shape(wall), PackResult(sim.initial_positions[:k].copy(), np.asarray(sim.springs).copy(),
                                            float(wall.element_radius), {})


SCENES = _Scenes()


def bench_table1(quick):
    frames = 2 if quick else 5
    base = {"elements": 2048, "res": (320, 180) if quick else (1280, 720), "dust": 16 if quick else 64}
    rows_def = {
        "a": [("320x180", dict(res=(320, 180)))] if quick else
             [(k, dict(res=tuple(int(v) for v in k.split("x")))) for k in PAPER["a"]],
        "b": [(n, dict(elements=n)) for n in ([128] if quick else PAPER["b"])],
        "c": [(n, dict(dust=n)) for n in ([8] if quick else PAPER["c"])],
        "d": [(n, dict(elements=n, render=False)) for n in ([128] if quick else PAPER["d"])],
    }
    scenes = SCENES
    out = {"base": {"elements": base["elements"], "screen": "%dx%d" % base["res"], "dust": base["dust"]},
           "frames_timed": frames, "frame_s": 1 / 60.0}
    for tab, rows in rows_def.items():
        res_rows = []
        for key, over in rows:
            c = {**base, "render": True, **over}
            sim, t_build = scenes.get(c["elements"])
            if tab == "d":
                pipe = make_pipeline(sim, render=False, debris=False, dust=False)
            else:
                pipe = make_pipeline(sim, c["res"][0], c["res"][1], c["dust"], render=c["render"])
            # the renderer before the fast path beside it, on the same frames (issue 25's comparison)
            prev = pipe.another_renderer(RenderParams.previous()) if pipe.renderer is not None else None
            try:
                r = run_frames(pipe, frames, prev)
            finally:
                gl = pipe.renderer.gl_renderer if pipe.renderer is not None else None
                if prev is not None:
                    prev.release()
                pipe.release()
            paper = PAPER[tab][key]
            r.update(key=str(key), elements=int(sim.state.n_elements), screen="%dx%d" % c["res"] if tab != "d" else "-",
                     dust=c["dust"] if tab != "d" else 0, substeps_per_frame=int(sim.substeps_per_frame),
                     dt=float(sim.dt), paper_fps=paper, ratio_to_paper=r["fps"] / paper, build_s=t_build)
            if gl:
                out["gl_renderer"] = gl
            res_rows.append(r)
            print(f"table1 ({tab}) {key}: {r['fps']:.2f} fps (paper {paper}), "
                  f"{r['substeps_per_frame']} substeps/frame", flush=True)
        out[tab] = res_rows
    return out


# ----------------------------------------------------------------------------- EDEM vs Yade
_YADE_WRAPPER = """
import os, sys
_SCRIPT = {script!r}
_real_exit = os._exit
def _exit(code=0):
    try:
        from yade import O
        nb = 0
        for i in O.interactions:
            p = i.phys
            if i.isReal and p is not None and getattr(p, "cohesionBroken", True) is False:
                nb += 1
        print("YADEBONDS bonds=%d" % nb, flush=True)
    finally:
        _real_exit(code)
os._exit = _exit
__file__ = _SCRIPT
exec(compile(open(_SCRIPT).read(), _SCRIPT, "exec"))
"""


def _yade_run(positions_file, steps, dt, threads, ball, pairs_file=None):
    with tempfile.NamedTemporaryFile("w", suffix="_yade_bonds.py", delete=False) as f:
        f.write(_YADE_WRAPPER.format(script=str(YADE_SCRIPT)))
        wrapper = f.name
    try:
        cmd = ["yade", "-n", "-j", str(threads), "-x", wrapper, positions_file, str(steps), repr(dt)]
        cmd += ([] if ball else ["noball"]) + ([f"pairs={pairs_file}"] if pairs_file else [])
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    finally:
        os.unlink(wrapper)
    line = [x for x in out.stdout.splitlines() if x.startswith("YADE ")]
    if not line:
        raise RuntimeError(f"yade failed (rc {out.returncode}): {out.stdout[-1500:]} {out.stderr[-1500:]}")
    rate = float(line[0].split("element_steps_per_s=")[1].split()[0])
    bl = [x for x in out.stdout.splitlines() if x.startswith("YADEBONDS")]
    bonds = int(bl[0].split("bonds=")[1]) if bl else None
    return rate, bonds


def bench_yade(quick):
    """Same spheres, dt and number of substeps in EdemSim and Yade (bench_edem.run_yade_comparison's
    set-up, returning the figures and the bond counts)."""
    if shutil.which("yade") is None:
        print("edem_vs_yade: skipped, yade not installed (apt-get install yade)", flush=True)
        return {"skipped": "yade not installed"}
    steps = 200 if quick else 2000
    repeats = 1 if quick else 3
    cases = [("wall_ball", True)] if quick else [("wall_ball", True), ("wall_standing", False)]
    thread_list = [1] if quick else [1, 2]
    runs = []
    for tag, ball in cases:
        for th in thread_list:
            sim, _ = SCENES.get(N_PAPER)
            sim.threads = th
            n = sim.object_elements(0).stop
            springs_initial = int(len(sim.springs))
            with tempfile.TemporaryDirectory() as d:
                p = os.path.join(d, "wall.txt")
                np.savetxt(p, np.c_[sim.state.pos[:n], sim.state.radius[:n]])
                pairs = sim.state.pairs[(sim.state.pairs < n).all(axis=1)]   # the wall's springs
                pp = os.path.join(d, "pairs.txt")
                np.savetxt(pp, pairs, fmt="%d")   # Yade bonds exactly these (same network)
                if not ball:
                    sim.state.pos[n] = [0.0, -50.0, 0.5]   # far away: no impact
                    sim.state.vel[n] = 0.0
                t = time.perf_counter()
                sim._run(5)   # compile / cache load, warm-up
                first = time.perf_counter() - t
                # several runs from the same start (the impact changes the work per step),
                # ours and Yade's taken in turn: the VM's speed drifts by tens of % over
                # minutes, and runs of one code all before the other's compared two phases
                snap = copy.deepcopy(sim)
                rates, yrates, ybonds = [], [], None
                for _ in range(repeats):
                    s2 = copy.deepcopy(snap)
                    t = time.perf_counter()
                    s2._run(steps)
                    rates.append(n * steps / (time.perf_counter() - t))
                    yr, ybonds = _yade_run(p, steps, sim.dt, th, ball, pp)
                    yrates.append(yr)
                ours = _median(rates)
                ours_bonds_end = int(s2.spring_intact.sum())
            yade = _median(yrates)
            r = {"case": tag, "threads": th, "elements": int(n), "dt": float(sim.dt), "steps": steps,
                 "ours_element_steps_per_s": ours, "yade_element_steps_per_s": yade, "ratio": ours / yade,
                 "bonds": springs_initial, "ours_bonds_intact_at_end": ours_bonds_end,
                 "yade_bonds_intact_at_end": ybonds,
                 "bonds_within_10pct": None if ybonds is None else
                 bool(abs(ybonds - ours_bonds_end) <= 0.1 * max(ours_bonds_end, 1)),
                 "ours_first_call_s": first, "repeats": repeats,
                 "ours_runs_element_steps_per_s": rates, "yade_runs_element_steps_per_s": yrates}
            runs.append(r)
            print(f"edem_vs_yade {tag} threads={th}: ours {ours / 1e6:.2f} M, yade {yade / 1e6:.3f} M "
                  f"element-steps/s, ratio {r['ratio']:.1f}x; bonds ours {ours_bonds_end} yade {ybonds}", flush=True)
    top = dict(runs[0])
    top["runs"] = runs
    # the comparison the target is about: each code at its own best thread count on this
    # machine (on the 2-core VM both are fastest on 2 threads, Yade by 1.4-2.0x)
    best = []
    for tag, _ in cases:
        rs = [r for r in runs if r["case"] == tag]
        o = max(rs, key=lambda r: r["ours_element_steps_per_s"])
        y = max(rs, key=lambda r: r["yade_element_steps_per_s"])
        b = {"case": tag, "ours_threads": o["threads"], "ours_element_steps_per_s": o["ours_element_steps_per_s"],
             "yade_threads": y["threads"], "yade_element_steps_per_s": y["yade_element_steps_per_s"],
             "ratio": o["ours_element_steps_per_s"] / y["yade_element_steps_per_s"]}
        best.append(b)
        print(f"edem_vs_yade {tag} best vs best: ours {b['ours_element_steps_per_s'] / 1e6:.2f} M "
              f"({b['ours_threads']} threads), yade {b['yade_element_steps_per_s'] / 1e6:.3f} M "
              f"({b['yade_threads']} threads), ratio {b['ratio']:.1f}x", flush=True)
    top["best_vs_best"] = best
    return top


# ----------------------------------------------------------------------------- scaling
def _scaling_worker(kind, n, quick, base_file):
    """One size in a fresh process (so that its peak RSS is its own): prints one JSON line."""
    be, bdd = bench_edem, bench_debris_dust
    repeats = 2 if quick else 3
    if kind == "edem":
        with open(base_file, "rb") as f:
            base_shape, base = pickle.load(f)
        warm = be.make_sim(base_shape, base)   # numba cache load / thread pool outside the measurement
        warm._run(2)                           # (kept alive: the measured sim must not reuse its pages)
        rss0 = _reset_peak_rss()
        shape, pr = (base_shape, base) if n == 2048 else be.tiled(n // 2048, base_shape, base)
        sim = be.make_sim(shape, pr)
        sim.threads = 1
        steps = max(20, min(300 if quick else 3000, int((3e6 if quick else 3e7) / n)))
        runs = [be.time_sim(sim, steps) for _ in range(repeats)]
        peak = _peak_rss()
        rate = _median([x[0] for x in runs])
        ne = int(sim.state.n_elements)
        r = {"elements": ne, "threads": 1, "steps": steps, "element_steps_per_s": rate,
             "ns_per_element_step": 1e9 / rate, "first_call_s": runs[0][1],
             "memory_per_element_bytes": (peak - rss0) / ne, "state_bytes_per_element": sim.memory_bytes() / ne}
    else:
        # one thread, as the EDEM rows: with numba's 2 threads on this 2-core VM every step
        # waited for a descheduled thread (7 ms a step at 2048 particles under load)
        numba.set_num_threads(1)
        bdd.bench_debris(64, 2)   # compile / cache load outside the measurement
        rss0 = _reset_peak_rss()
        d = bdd.bench_debris(n, 5 if quick else 20)
        peak = _peak_rss()
        r = {"particles": n, "threads": 1, "step_ms": d["median_ms"], "ns_per_particle_step": d["median_ms"] * 1e6 / n,
             "memory_per_particle_bytes": (peak - rss0) / n}
    print("WORKER " + json.dumps(r), flush=True)


def _worker_call(kind, n, quick, base_file):
    cmd = [sys.executable, "-m", "destruction_sim.bench.suite", "--_worker", kind, str(n), str(int(quick)), base_file]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    line = [x for x in res.stdout.splitlines() if x.startswith("WORKER ")]
    if res.returncode != 0 or not line:
        raise RuntimeError(f"scaling worker {kind} {n} failed (rc {res.returncode}): {res.stderr[-2000:]}")
    return json.loads(line[0][7:])


def bench_scaling(quick, tmp):
    """EDEM and debris per size in a fresh process each (peak RSS growth from the point just
    before the size's objects are made: VmHWM reset through /proc/self/clear_refs); dust here."""
    bdd = bench_debris_dust
    sizes = [2048, 16384] if quick else [2048, 16384, 131072, 1048576]
    base_file = os.path.join(tmp, "slab2048.pkl")
    with open(base_file, "wb") as f:
        pickle.dump(SCENES.wall_packing(), f)
    edem, debris = [], []
    for n in sizes:
        r = _worker_call("edem", n, quick, base_file)
        edem.append(r)
        print(f"scaling edem {r['elements']}: {r['ns_per_element_step']:.1f} ns/element-substep, "
              f"{r['memory_per_element_bytes']:.0f} B/element peak RSS", flush=True)
    # 2048 again after the largest, then the largest and 2048 in turn: the VM's speed drifts
    # by 10-40 % over minutes, and a slow phase during one run moved a single ratio by as
    # much (x1.16-1.60 in one session). Each run of the largest size is taken against the
    # mean of the 2048 runs just before and after it, and the ratio is the median of those.
    again = _worker_call("edem", sizes[0], quick, base_file)
    print(f"scaling edem {again['elements']} again: {again['ns_per_element_step']:.1f} ns/element-substep",
          flush=True)
    largest, small = [edem[-1]], [edem[0], again]
    for _ in range(SCALING_TURNS):
        for n, runs in ((sizes[-1], largest), (sizes[0], small)):
            r = _worker_call("edem", n, quick, base_file)
            runs.append(r)
            print(f"scaling edem {r['elements']} in turn: {r['ns_per_element_step']:.1f} ns/element-substep",
                  flush=True)
    turns = [x["ns_per_element_step"] / (0.5 * (a["ns_per_element_step"] + b["ns_per_element_step"]))
             for x, a, b in zip(largest, small, small[1:])]
    for n in sizes:
        r = _worker_call("debris", n, quick, base_file)
        debris.append(r)
        print(f"scaling debris {n}: {r['ns_per_particle_step']:.1f} ns/particle-step, "
              f"{r['memory_per_particle_bytes']:.0f} B/particle", flush=True)
    dust = []
    for n in ([32] if quick else [32, 64, 128]):
        r = bdd.bench_dust(n, 3 if quick else (20 if n < 128 else 5), True)   # the defaults: detail layers on
        dust.append({"n": n, "cells": n ** 3, "step_ms": r["median_ms"], "min_ms": r["min_ms"],
                     "ns_per_cell_step": r["median_ms"] * 1e6 / n ** 3})
        print(f"scaling dust {n}^3: {r['median_ms']:.1f} ms/step", flush=True)
    return {"edem": edem, "edem_2k_again": again, "debris": debris, "dust": dust,
            "edem_largest_runs": largest, "edem_2k_runs": small,
            "edem_cost_ratios_largest_to_2k": turns,
            "edem_cost_ratio_largest_to_2k": _median(turns),
            "edem_2k_drift": again["ns_per_element_step"] / edem[0]["ns_per_element_step"]}


# ----------------------------------------------------------------------------- graph, start-up
def dsim_command() -> list[str]:
    """The installed ``dsim`` console script (ament index), else ``python -m destruction_sim.cli.dsim``."""
    try:
        exe = Path(get_package_prefix("destruction_sim")) / "lib" / "destruction_sim" / "dsim"
        if exe.is_file():
            return [str(exe)]
    except (PackageNotFoundError, OSError):   # not installed through colcon
        pass
    return [sys.executable, "-m", "destruction_sim.cli.dsim"]


def dsim_run(frames, out, extra=(), env=None, timeout=900):
    """``dsim run wall_ball --frames N --out OUT``; returns (summary, edem report, wall s)."""
    cmd = dsim_command() + ["run", "wall_ball", "--frames", str(frames), "--out", str(out)] + list(extra)
    t = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env or dict(os.environ))
    wall = time.monotonic() - t
    if res.returncode != 0:
        raise RuntimeError(f"dsim run failed (rc {res.returncode}): {res.stdout[-1500:]} {res.stderr[-1500:]}")
    summary = json.loads((Path(out) / "summary.json").read_text())
    edem = json.loads((Path(out) / "reports" / "edem_node.json").read_text())
    return summary, edem, wall


def _dir_bytes(p):
    return sum(f.stat().st_size for f in Path(p).rglob("*") if f.is_file())


def bench_graph(quick, tmp):
    frames = 3 if quick else 30
    w, h = 640, 360
    pipe = make_pipeline(SCENES.get(N_PAPER)[0], w, h, 64)
    try:
        ip = run_frames(pipe, frames)
    finally:
        pipe.release()
    out = Path(tmp) / "graph_run"
    summary, edem, wall = dsim_run(frames, out)
    fw = edem["frame_wall_s"]        # publication wall time of each frame; frame 0 -> 1 holds the compile
    per = (fw[-1] - fw[1]) / max(1, len(fw) - 2)
    g = {"fps": 1.0 / per, "ms_per_frame": per * 1e3, "frames": frames, "first_frame_s": fw[1] - fw[0]}
    span = edem["wall_time_s"]
    rec = json.loads((out / "reports" / "bag_recorder.json").read_text())
    bag_bytes = _dir_bytes(out / "bag")
    recorder = {"messages": rec.get("message_count", 0), "bytes": bag_bytes,
                "messages_per_s": rec.get("message_count", 0) / span, "MB_per_s": bag_bytes / span / 1e6,
                "over_s": span}
    shutil.rmtree(out, ignore_errors=True)
    print(f"graph: in-process {ip['fps']:.2f} fps, node graph {g['fps']:.2f} fps", flush=True)
    bt = bench_transport
    domain = int(os.environ.get("ROS_DOMAIN_ID", "90"))
    transport = []
    # quick: one transport per size (100k ElementStates = 6.5 MB under DEFAULT took > 120 s for 15
    # messages here: UDP fragments; LARGE_DATA is the setting meant for it)
    cases = [(2048, 40, "DEFAULT"), (100_000, 20, "LARGE_DATA")] if quick else \
        [(n, c, tr) for n, c in ((2048, 600), (100_000, 100)) for tr in ("DEFAULT", "LARGE_DATA")]
    for n, count, tr in cases:
        r = bt.run_case(n, count, tr, domain)
        if not r["msgs_per_s"] > 0:
            raise RuntimeError(f"transport {n} {tr}: {r['received']} of {count} messages received")
        transport.append(r)
        print(f"transport {n} {tr}: {r['msgs_per_s']:.0f} msg/s {r['MB_per_s']:.1f} MB/s", flush=True)
    return {"screen": f"{w}x{h}", "dust": 64, "elements": 2048, "in_process": ip, "graph": g,
            "graph_overhead": g["ms_per_frame"] / ip["ms_per_frame"] - 1.0, "transport": transport,
            "recorder": recorder}


def bench_startup(quick, tmp):
    # quick: edem_node and the recorder alone (a cold full graph compiles every node: ~75 s here)
    extra = ["--no-render", "--skip-node", "debris_node", "--skip-node", "dust_node"] if quick else []
    res = {"graph": "edem_node + bag_recorder" if quick else "full (edem, debris, dust, render, recorder)"}
    for kind, reps in (("cold", 1), ("warm", 1 if quick else 3)):
        runs = []
        for k in range(reps):
            env = dict(os.environ)
            cache = None
            if kind == "cold":
                cache = tempfile.mkdtemp(prefix="numba_cold_", dir=tmp)
                env["NUMBA_CACHE_DIR"] = cache
            out = Path(tmp) / f"startup_{kind}_{k}"
            s, _, wall = dsim_run(1, out, extra, env=env)
            runs.append((s["time_to_first_frame_s"], wall))
            shutil.rmtree(out, ignore_errors=True)
            if cache:
                shutil.rmtree(cache, ignore_errors=True)
        res[kind] = {"first_frame_s": _median([r[0] for r in runs]), "run_1_frame_s": _median([r[1] for r in runs]),
                     "runs": len(runs)}
        print(f"startup {kind}: first frame {res[kind]['first_frame_s']:.1f} s, "
              f"1-frame run {res[kind]['run_1_frame_s']:.1f} s", flush=True)
    return res


def bench_outcome_section(quick: bool) -> dict:
    """Destruction outcome of perturbed wall_ball runs, the reference against the reference at
    half dt (bench_outcome; a new EDEM loop is judged by adding it to its VARIANTS)."""
    cfg = scene.load_scene_file(scene.scene_path("wall_ball"))
    runs, dur = (2, 0.05) if quick else (10, 1.0)
    res = bench_outcome.judge(cfg, [bench_outcome.VARIANTS["half_dt"]], runs, 0, dur,
                              log=lambda s: print(s, flush=True))
    out = {"scene": "wall_ball", "runs": runs, "duration_s": dur, "variants": {}}
    for name, v in res["variants"].items():
        print(outcome.format_table(v["rows"], f"outcome: wall_ball, reference vs {name}"), flush=True)
        out["variants"][name] = {"passed": v["passed"], "rows": [dataclasses.asdict(r) for r in v["rows"]]}
    return out


def bench_activity_section(quick: bool) -> dict:
    """Sleeping elements against full integration in the same process: a row of wall_ball
    walls hit at the first (1 and 512 copies = 1M elements; quick: 1 and 4) and wall_ball
    itself (bench_activity)."""
    from destruction_sim.core.threads import auto_threads  # deferred: as the other sections' imports
    if quick:
        return bench_activity.bench((1, 4), n_frames=3, ref_frames=1, threads=auto_threads(0), scenes=(),
                                    log=lambda s: print(s, flush=True))
    return bench_activity.bench((1, 64, 512), n_frames=20, ref_frames=2, threads=auto_threads(0),
                                scenes=("wall_ball",), scene_frames=30, log=lambda s: print(s, flush=True))


# ----------------------------------------------------------------------------- entry points
def run(args) -> int:
    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS + OPTIONAL_SECTIONS]
    if bad:
        print(f"dsim bench: unknown section(s) {', '.join(bad)} (have {', '.join(SECTIONS + OPTIONAL_SECTIONS)})",
              file=sys.stderr)
        return 2
    command = "dsim bench" + (" --quick" if args.quick else "") + \
        ("" if list(only) == list(SECTIONS) else " --only " + ",".join(only))
    res = {"quick": bool(args.quick), "command": command, "machine": machine_info(), "sections": {}, "errors": {}}
    tmp = tempfile.mkdtemp(prefix="dsim_bench_")
    jobs = {"table1": lambda: bench_table1(args.quick), "yade": lambda: bench_yade(args.quick),
            "scaling": lambda: bench_scaling(args.quick, tmp), "graph": lambda: bench_graph(args.quick, tmp),
            "startup": lambda: bench_startup(args.quick, tmp), "outcome": lambda: bench_outcome_section(args.quick),
            "activity": lambda: bench_activity_section(args.quick)}
    try:
        for name in only:
            key = "edem_vs_yade" if name == "yade" else name
            t = time.perf_counter()
            try:
                r = jobs[name]()
            except Exception as e:  # noqa: BLE001  (a section's failure is recorded, the run goes on)
                r = {"error": f"{type(e).__name__}: {e}\n{traceback.format_exc()}"}
                res["errors"][key] = f"{type(e).__name__}: {e}"
                print(f"dsim bench: section {key} failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            r["section_s"] = time.perf_counter() - t
            res["sections"][key] = r
            if name == "scaling" and "error" not in r:
                e2k = next(x for x in r["edem"] if x["elements"] == 2048)
                res["sections"]["edem"] = {"element_steps_per_s": {"2048": e2k["element_steps_per_s"]},
                                           "threads": e2k["threads"], "scene": "standing 2048-element wall"}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    res["total_s"] = time.perf_counter() - t_start
    (out / "bench.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    (out / "bench.md").write_text(markdown(res) + "\n")
    print(f"dsim bench: {out / 'bench.json'}, {out / 'bench.md'} ({res['total_s']:.0f} s)"
          + (f"; FAILED sections: {', '.join(res['errors'])}" if res["errors"] else ""), flush=True)
    return 1 if res["errors"] else 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--_worker"]:
        _scaling_worker(argv[1], int(argv[2]), bool(int(argv[3])), argv[4])
        return 0
    ap = argparse.ArgumentParser(prog="dsim bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
