"""EDEM alone, a whole scene frame by frame at its own step against another step, in one process.

    .venv/bin/python -m destruction_sim.bench.bench_step                       # the paper's three scenes, against 500 substeps
    .venv/bin/python -m destruction_sim.bench.bench_step --scene wall_ball --against 315

Both runs are built from the same scene file (sleeping as the scene says), differ only in
``dt`` (``--against`` substeps per frame for the other one) and advance frame by frame
interleaved, alternating which goes first, so that the machine's speed swings (a shared second
vCPU here) fall on both alike. Per run: mean, 99th percentile and worst wall time per frame
over the scene's duration after one warm-up frame, and the ratio of the means and of the worst
frames. Whether the destruction is the same at both steps is not shown here: that is
``bench_outcome --variants dt_x<F>`` (docs/sleeping.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from destruction_sim.core import scene
from destruction_sim.core.params import ConfigError

SCENES = ("wall_ball", "fragile_wall_ball", "column_ball")


def frame_times(sims: dict, frames: int) -> dict:
    """{name: wall seconds of each frame} for ``frames`` frames of every sim in ``sims``, one
    frame each in turn (the first to go alternates)."""
    out = {k: [] for k in sims}
    order = list(sims)
    for f in range(frames):
        for k in (order if f % 2 == 0 else order[::-1]):
            t0 = time.perf_counter()
            sims[k].advance_frame()
            out[k].append(time.perf_counter() - t0)
    return out


def _stats(t) -> dict:
    ms = np.asarray(t) * 1e3
    return {"mean_ms": float(ms.mean()), "p99_ms": float(np.percentile(ms, 99)), "worst_ms": float(ms.max()),
            "fps": float(1e3 / ms.mean())}


def compare(name: str, against: int) -> dict:
    """The scene at its dt ("scene") and at 1 / (frame_rate * against) ("against")."""
    cfg = scene.load_scene_file(scene.resolve_scene(name))
    other = dataclasses.replace(cfg, dt=1.0 / (cfg.frame_rate * against))
    sims = {"scene": scene.build(cfg), "against": scene.build(other)}
    for s in sims.values():
        s.advance_frame()                      # numba compilation and first-call costs out of the figures
    frames = int(round(cfg.duration * cfg.frame_rate)) - 1
    t = frame_times(sims, frames)
    row = {"scene": name, "frames": frames}
    for k, s in sims.items():
        row[k] = dict(_stats(t[k]), substeps_per_frame=int(s.substeps_per_frame), dt=float(s.dt),
                      elements_fractured=int(s.elements_fractured), springs_broken=int(s.springs_broken))
    row["speedup_mean"] = row["against"]["mean_ms"] / row["scene"]["mean_ms"]
    row["speedup_worst"] = row["against"]["worst_ms"] / row["scene"]["worst_ms"]
    return row


def line(r: dict) -> str:
    a, b = r["scene"], r["against"]
    return (f"{r['scene']}: {a['substeps_per_frame']} substeps {a['mean_ms']:.1f} / {a['p99_ms']:.1f} / "
            f"{a['worst_ms']:.1f} ms ({a['fps']:.1f} fps), {b['substeps_per_frame']} substeps {b['mean_ms']:.1f} / "
            f"{b['p99_ms']:.1f} / {b['worst_ms']:.1f} ms ({b['fps']:.1f} fps) [mean / p99 / worst per frame]; "
            f"speed-up {r['speedup_mean']:.2f} (worst frame {r['speedup_worst']:.2f}); fractured "
            f"{a['elements_fractured']} vs {b['elements_fractured']} (one run each: not an outcome comparison)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", action="append", help=f"built-in scene or params file (default {', '.join(SCENES)})")
    ap.add_argument("--against", type=int, default=500, metavar="SUBSTEPS",
                    help="substeps per frame of the other run (default 500: the scenes' step before 1.2x)")
    ap.add_argument("--json", help="also write the rows here")
    a = ap.parse_args(argv)
    if a.against < 1:
        print(f"bench_step: --against {a.against}: must be >= 1 substep per frame", file=sys.stderr)
        return 2
    rows = []
    for name in a.scene or SCENES:
        try:
            rows.append(compare(name, a.against))
        except (ConfigError, ValueError) as e:    # unknown scene; --against above the allowed step
            print(f"bench_step: {name}: {e}", file=sys.stderr)
            return 2
        print(line(rows[-1]), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
