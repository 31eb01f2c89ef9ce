"""Compile the numba kernels into their on-disk cache (``dsim warm``; setup.sh runs it).

    python -m destruction_sim.cli.warm [--scene NAME] [--max-frames N]

The kernels are ``@njit(cache=True)``: the first process that calls one compiles it
(about two minutes in all on a 2-core VM) and writes it next to its source
(``__pycache__``); every later process loads it in well under a second. Without this step
that first process is whichever node or test starts first, and nodes started together
each compile the same kernels at once. This runs the default path of a frame of every
simulation in one process, without ROS (``pipeline.InProcess``, no renderer): the
fragile-ball scene (256 elements, its default materials) until its first element
fractures, so that EDEM, fracture, debris spawning and stepping, and the dust step with
its default solver are all compiled. Other dust solvers and advection schemes compile on
first use. Prints one line per stage with its time; exit status 2 if no element fractured
within ``--max-frames`` (the debris kernels would then be left cold).
The EDEM kernels' cache entries are stamped with the hash of all the EDEM kernel
sources (core/edem/numba_setup.py), printed on the first line: an edit to any of them
makes every EDEM entry stale, and the next warm compiles them again.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time

import numpy as np

from destruction_sim.core.params import ConfigError

DEFAULT_SCENE = "fragile_wall_ball"


def warm(scene: str = DEFAULT_SCENE, max_frames: int = 120, dust_resolution: int = 16, out=None) -> int:
    """Run ``scene`` in-process until its first fracture has been passed on to debris and
    dust. Returns the number of frames run; raises RuntimeError when none fractured."""
    # deferred: the numba kernels load in seconds; dsim's other commands start without them
    from destruction_sim.core import scene as scene_mod
    from destruction_sim.core.edem.numba_setup import EDEM_SOURCE_HASH  # deferred: as above
    from destruction_sim.pipeline import InProcess  # deferred: as above

    out = sys.stdout if out is None else out    # (at call time: sys.stdout may have been replaced)
    print(f"warm: EDEM kernel sources {EDEM_SOURCE_HASH} (the stamp of their cache entries)", file=out, flush=True)
    t0 = time.perf_counter()
    warm_render_kernels()
    print(f"warm: renderer's vertex-cache kernel in {time.perf_counter() - t0:.1f} s", file=out, flush=True)
    t0 = time.perf_counter()
    warm_build_kernels()
    print(f"warm: scene building (a mesh object packed, its critical step) in {time.perf_counter() - t0:.1f} s",
          file=out, flush=True)
    t0 = time.perf_counter()
    cfg = scene_mod.load_scene_file(scene_mod.scene_path(scene))
    p = InProcess(cfg, dust_resolution=dust_resolution)
    print(f"warm: {scene} built (packing, springs) in {time.perf_counter() - t0:.1f} s", file=out, flush=True)
    fractured = 0
    for frame in range(1, max_frames + 1):
        t = time.perf_counter()
        ev = p.step()
        fractured += len(ev.element_fractures)
        if frame == 1 or fractured:
            print(f"warm: frame {frame}: {time.perf_counter() - t:.1f} s", file=out, flush=True)
        if fractured and p.debris.state.n:
            p.step()     # debris and dust stepped with particles in flight
            print(f"warm: kernels compiled and cached in {time.perf_counter() - t0:.1f} s "
                  f"({frame + 1} frames, {fractured} elements fractured)", file=out, flush=True)
            return frame + 1
    raise RuntimeError(f"warm: no element of {scene} fractured in {max_frames} frames: the debris kernels "
                       f"were not compiled (raise --max-frames)")


@contextlib.contextmanager
def _scene_cache_off():
    """DSIM_CACHE_DIR=off inside (core/cache.py), restored after."""
    old = os.environ.get("DSIM_CACHE_DIR")
    os.environ["DSIM_CACHE_DIR"] = "off"
    try:
        yield
    finally:
        if old is None:
            del os.environ["DSIM_CACHE_DIR"]
        else:
            os.environ["DSIM_CACHE_DIR"] = old


def warm_build_kernels() -> None:
    """Compile what building a scene runs when the scene cache (core/cache.py) has no entry
    for it: the packing's relaxation, a mesh file's checks and BVH queries, the measured
    critical step's polygon contacts. An octahedron written as OBJ, loaded, packed with a few
    elements on a floor and its dt checked, with the cache off (an entry stored by an earlier
    install would skip them, as the warm scene's build may)."""
    from destruction_sim.core import packing  # deferred: numba, as above
    from destruction_sim.core.edem.sim import EdemSim  # deferred: as above
    from destruction_sim.core.params import make_material  # deferred: as above
    from destruction_sim.core.shapes import TriangleMesh  # deferred: as above

    v = 0.1 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    t = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "octahedron.obj")
        with open(path, "w") as f:
            f.writelines([f"v {x:g} {y:g} {z:g}\n" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t])
        with _scene_cache_off():
            shape = TriangleMesh.from_file(path)
            pack = packing.fill(shape, 12, 0.02, seed=0)
            sim = EdemSim(dt=1e-5)
            sim.add_floor(float(pack.positions[:, 2].min()))     # the lowest element touches it
            sim.add_edem_object("octahedron", shape, pack, make_material("concrete"))
            sim.advance_frame()


def warm_render_kernels() -> None:
    """Compile the renderer's CPU eq. (8), its run finder and its face sealing (render_node's first
    frames would pay for them otherwise); no GL needed: they are called on a one-vertex cell."""
    from destruction_sim.render.eq8_cpu import dirty_runs, eq8_runs  # deferred: numba, as above

    out = np.zeros((1, 4), np.float32)
    slots = np.array([[0, 0xFFFFFFFF, 0xFFFFFFFF, 0xFFFFFFFF]], np.uint32)   # the cell's one vertex: element 0 only
    eq8_runs(np.zeros(1, np.int64), np.ones(1, np.int64), slots,
             np.zeros(1, np.int32), np.zeros((1, 4, 3), np.float32), np.array([[1, 0, 0, 0]], np.uint8),
             np.zeros((1, 3), np.float32), np.array([[0, 0, 0, 1]], np.float32), np.ones(1, np.float32), out)
    dirty_runs(np.ones(1, bool), slots, np.zeros(1, bool), np.zeros(1, np.int64), np.zeros(1, np.int64))
    from destruction_sim.render.sealing import sealed_within  # deferred: numba, as above

    i1 = np.zeros(1, np.int64)
    sealed_within(out, i1, 1, slots, np.ones(1, bool),
                  (np.zeros(3), np.array([0.0, 1.0, 0.0]), 100.0, 0.25), (i1, i1, np.ones(1, np.int64), i1, -1 - i1))


def add_arguments(parser):
    parser.add_argument("--scene", default=DEFAULT_SCENE, help=f"built-in scene to run (default {DEFAULT_SCENE})")
    parser.add_argument("--max-frames", type=int, default=120, help="give up after this many frames (default 120)")
    return parser


def run(args) -> int:
    """``dsim warm``: 0, or 2 with the reason on stderr (no fracture, unknown scene)."""
    try:
        warm(args.scene, args.max_frames)
    except (RuntimeError, ConfigError) as e:
        print(f"dsim: {e}", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m destruction_sim.cli.warm", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    return run(add_arguments(ap).parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
