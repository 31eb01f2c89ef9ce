"""Cost that follows activity: EDEM frame times with sleeping elements on, against full
integration (the reference) measured in the same process.

    python -m destruction_sim.bench.bench_activity [--tiles 1,512] [--frames 20] [--ref-frames 3]
        [--threads 1] [--json out.json]

Cases: ``tiles`` copies of the wall_ball wall (2048 elements, its material and packing)
in a row on the floor, 0.1 m apart (512 copies = 1,048,576 elements over 563 m), one
object, hit by the wall_ball ball (0.15 m steel, 20 m/s) at the first copy. Per case and loop (sleep on, all
cases' frames alternated in one process; then off for ``ref_frames`` frames: the reference
costs ~40 s a frame at 1M): the frame times (mean, 99th percentile, worst), the awake EDEM
elements per frame, wake-ups and sleeps. ``scale_ratio``: the largest case's mean frame time
with sleeping over the 1-copy case's, at about the same number of awake elements (issue
target: within 3x); ``scale_ratio_worst``: the same for their worst frames.
Also the paper's own scenes with sleeping on and off (``--scenes``), where after the impact
the whole object keeps vibrating above the sleep speed for the run (see activity.py).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numba
import numpy as np

from destruction_sim.core import params, scene
from destruction_sim.core.edem.sim import EdemSim
from destruction_sim.core.packing import PackResult
from destruction_sim.core.shapes import Box

WALL_PITCH = 1.1     # m between the copies' centres (0.1 m gaps)


def wall_ball_parts():
    """(wall shape, PackResult, material, dt) of wall_ball's wall, from its built scene."""
    cfg = scene.load_scene_file(scene.scene_path("wall_ball"))
    sim = scene.build(cfg)
    sl = sim.object_elements(0)
    s = sim.state
    pos = s.pos[sl].copy()
    on = (s.pairs[:, 0] >= sl.start) & (s.pairs[:, 0] < sl.stop)
    springs = s.pairs[on] - sl.start
    o = cfg.objects[0]
    shape = Box(list(o.center), list(np.asarray(o.size) / 2.0))
    mat = params.make_material(o.material, o.material_overrides)
    return shape, PackResult(pos, springs, float(s.radius[sl].max()), {}), mat, cfg.dt


def row_of_walls(n, shape, pack, pitch=WALL_PITCH):
    """n copies of a packed wall in one row along x, ``pitch`` m apart, as one object (the
    mass per element of the single wall: a box of n times its volume)."""
    m = len(pack.positions)
    pos = np.concatenate([pack.positions + np.array([c * pitch, 0.0, 0.0]) for c in range(n)])
    spr = np.concatenate([pack.springs + c * m for c in range(n)])
    lo, hi = shape.bounds()
    he = (hi - lo) / 2
    return Box([0, 0, he[2]], [he[0] * n, he[1], he[2]]), PackResult(pos, spr, pack.radius, dict(pack.stats))


def tiled_ball(n_tiles, parts, sleep, threads):
    """``n_tiles`` copies of the wall in a row (bench_edem.tiled's square layout puts walls
    behind the one hit, and the ball, which passes through a wall, would hit them too) and
    the ball aimed at the first."""
    shape, pack, mat, dt = parts
    if n_tiles > 1:
        shape, pack = row_of_walls(n_tiles, shape, pack)
    sim = EdemSim(dt=dt, threads=threads)
    sim.add_floor(0.0, half_size=WALL_PITCH * n_tiles + 5.0)
    sim.add_edem_object("walls", shape, pack, mat)
    sim.freeze_initial()
    sim.spawn_rigid_sphere([0.0, -0.4, 0.5], 0.15, velocity=[0.0, 20.0, 0.0], material=params.make_material("steel"))
    sim.sleep = sleep
    return sim


def frame(sim, run):
    """One frame of sim, its time (s) and activity appended to run = (t, aw, wk, sl)."""
    t0 = time.perf_counter()
    ev = sim.advance_frame()
    run[0].append(time.perf_counter() - t0)
    run[1].append(ev.awake)
    run[2].append(ev.wakeups)
    run[3].append(ev.sleeps)


def frames(sim, n):
    """Frame times (s) and activity of n frames."""
    run = ([], [], [], [])
    for _ in range(n):
        frame(sim, run)
    return run


def summary(t, aw, wk, sl, elements):
    a = np.asarray(t[1:] if len(t) > 1 else t)     # frame 1 holds the first call's set-up
    return {"elements": int(elements), "frames": len(t), "mean_ms": float(a.mean() * 1e3),
            "p99_ms": float(np.percentile(a, 99) * 1e3), "worst_ms": float(a.max() * 1e3),
            "first_ms": float(t[0] * 1e3), "fps": float(1.0 / a.mean()),
            "frame_ms": [round(x * 1e3, 2) for x in t], "awake": aw, "wakeups": wk, "sleeps": sl,
            "awake_mean": float(np.mean(aw[1:] if len(aw) > 1 else aw))}


def _result(sim, t, aw, wk, sl):
    r = summary(t, aw, wk, sl, sim.state.n_elements)
    r["springs_broken"], r["elements_fractured"] = int(sim.springs_broken), int(sim.elements_fractured)
    return r


def run_cases(tiles, parts, n_frames, ref_frames, threads, log=print):
    """Every case with sleeping, their frames alternated (frame k of each case in turn, the
    order reversed every frame: the machine's swings hit all cases alike, so the scale ratio
    is a paired figure); then each case's reference alone (at 1M it is ~40 s a frame)."""
    cases = [{"tiles": n} for n in tiles]
    if n_frames > 0:
        sims = [tiled_ball(n, parts, True, threads) for n in tiles]
        for sim in sims:
            sim._run(1)      # compile / build the lists outside the timed frames
        runs = [([], [], [], []) for _ in sims]
        for f in range(n_frames):
            order = range(len(sims)) if f % 2 == 0 else reversed(range(len(sims)))
            for k in order:
                frame(sims[k], runs[k])
        for res, sim, run in zip(cases, sims, runs):
            res["sleep"] = _result(sim, *run)
        del sims
    for res in cases:
        if ref_frames > 0:
            sim = tiled_ball(res["tiles"], parts, False, threads)
            sim._run(1)
            res["reference"] = _result(sim, *frames(sim, ref_frames))
            del sim
        for key in ("sleep", "reference"):
            if key in res:
                r = res[key]
                log(f"activity {res['tiles']} tile(s), {r['elements']} elements, {key}: mean {r['mean_ms']:.0f} ms, "
                    f"p99 {r['p99_ms']:.0f} ms, worst {r['worst_ms']:.0f} ms, awake {r['awake_mean']:.0f}")
        if "sleep" in res and "reference" in res:
            res["speedup"] = res["reference"]["mean_ms"] / res["sleep"]["mean_ms"]
    return cases


def run_scenes(names, n_frames, threads, log=print):
    out = {}
    for name in names:
        out[name] = {}
        for key, sleep in (("sleep", True), ("reference", False)):
            sim = scene.load(name)
            sim.threads = threads
            sim.sleep = sleep
            r = summary(*frames(sim, n_frames), sim.state.n_elements)
            r["springs_broken"], r["elements_fractured"] = int(sim.springs_broken), int(sim.elements_fractured)
            out[name][key] = r
            log(f"activity {name} {key}: mean {r['mean_ms']:.0f} ms, p99 {r['p99_ms']:.0f} ms, "
                f"worst {r['worst_ms']:.0f} ms, awake {r['awake_mean']:.0f}")
        out[name]["speedup"] = out[name]["reference"]["mean_ms"] / out[name]["sleep"]["mean_ms"]
    return out


def bench(tiles=(1, 512), n_frames=20, ref_frames=3, threads=1, scenes=("wall_ball",), scene_frames=30,
          log=print):
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    parts = wall_ball_parts()
    res = {"threads": threads, "cases": run_cases(tiles, parts, n_frames, ref_frames, threads, log)}
    small = next((c for c in res["cases"] if c["tiles"] == 1), None)
    big = max(res["cases"], key=lambda c: c["tiles"])
    if small is not None and big is not small and "sleep" in small and "sleep" in big:
        res["scale_ratio"] = big["sleep"]["mean_ms"] / small["sleep"]["mean_ms"]
        res["scale_ratio_worst"] = big["sleep"]["worst_ms"] / small["sleep"]["worst_ms"]
        res["scale_awake"] = [small["sleep"]["awake_mean"], big["sleep"]["awake_mean"]]
        log(f"activity: {big['tiles']} tiles / 1 tile frame time with sleeping {res['scale_ratio']:.2f}, worst frames "
            f"{res['scale_ratio_worst']:.2f} (awake {res['scale_awake'][0]:.0f} vs {res['scale_awake'][1]:.0f})")
    if scenes:
        res["scenes"] = run_scenes(scenes, scene_frames, threads, log)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiles", default="1,512", help="comma list of wall copies (512: 1M elements)")
    ap.add_argument("--frames", type=int, default=20, help="frames per case with sleeping on")
    ap.add_argument("--ref-frames", type=int, default=3, help="frames per case of the reference (0: none)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scenes", default="wall_ball", help="comma list of scenes also timed on and off ('' none)")
    ap.add_argument("--scene-frames", type=int, default=30)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    res = bench([int(x) for x in a.tiles.split(",") if x], a.frames, a.ref_frames, a.threads,
                [x for x in a.scenes.split(",") if x], a.scene_frames)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
