"""The node graph against the same cores in one process, on wall_ball (offline).

    . tools/env.sh
    unshare -n -- bash -c 'ip link set lo up && python -m destruction_sim.bench.bench_graph --frames 30'

In-process: EdemSim.advance_frame -> DebrisSim spawn + step -> DustSim sources + step ->
Renderer.render, one frame after the other (what the nodes do, without messages).
Graph: `dsim run wall_ball --frames N` (edem, debris, dust, render nodes and the recorder,
one process each, offline lockstep), timed from the first frame to the last by edem_node.
Both skip the first frame (numba compile, scene build). Prints frames/s and the overhead.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from destruction_sim.core import scene
from destruction_sim.pipeline import InProcess

from .suite import dsim_command


def in_process(frames: int, width: int, height: int, render: bool) -> dict:
    p = InProcess(scene.load_scene_file(scene.scene_path("wall_ball")), *((width, height) if render else (0, 0)))
    times = []
    for k in range(frames + 1):
        t0 = time.perf_counter()
        p.step()
        if render:
            p.render()
        times.append(time.perf_counter() - t0)
    p.release()
    t = np.array(times[1:])
    return {"frames": frames, "fps": float(1.0 / t.mean()), "ms_per_frame": float(t.mean() * 1e3)}


def graph(frames: int, render: bool) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench_graph_")) / "run"
    cmd = dsim_command() + ["run", "wall_ball", "--frames", str(frames), "--out", str(out)]
    if not render:
        cmd.append("--no-render")
    subprocess.run(cmd, check=True, capture_output=True, text=True, env=dict(os.environ, ROS_DOMAIN_ID="97"))
    edem = json.loads((out / "reports" / "edem_node.json").read_text())
    w = edem["frame_wall_s"]        # wall time of each frame's publication; skip frame 0 -> 1 (compile)
    per = (w[-1] - w[1]) / max(1, len(w) - 2)
    return {"frames": frames, "fps": 1.0 / per, "ms_per_frame": per * 1e3, "out": str(out)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    ip = in_process(a.frames, a.width, a.height, not a.no_render)
    g = graph(a.frames, not a.no_render)
    res = {"in_process": ip, "graph": g, "graph_overhead": g["ms_per_frame"] / ip["ms_per_frame"] - 1.0}
    print(f"wall_ball, {a.frames} frames, render {'off' if a.no_render else f'{a.width}x{a.height}'}:")
    print(f"  in one process : {ip['fps']:.2f} frames/s ({ip['ms_per_frame']:.0f} ms/frame)")
    print(f"  node graph     : {g['fps']:.2f} frames/s ({g['ms_per_frame']:.0f} ms/frame)")
    print(f"  graph overhead : {100 * res['graph_overhead']:+.0f} %")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
