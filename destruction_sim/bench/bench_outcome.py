"""Outcome ensembles: does a variant of the EDEM loop destroy a scene the way the
full-integration reference does?

Usage: python -m destruction_sim.bench.bench_outcome [--scene wall_ball] [--runs 10] [--variants half_dt]
       [--duration S] [--seed 0] [--dust-resolution 64] [--json out.json]

For a scene, ``runs`` perturbed runs of the reference and of each variant: run i of every
ensemble gets the same perturbation (seed + i): the impactor (the object moving fastest at
the start) shifted by up to +-1 cm across its direction of flight (the impact point) and
its speed scaled by up to +-1 % (uniform). Each run is the in-process pipeline
(``pipeline.InProcess``: EDEM -> debris -> dust, no renderer) for ``duration`` seconds of
frames; its outcome is ``core.outcome.run_metrics``. The table per variant: metric,
reference mean +- std, variant mean +- std, the acceptance test of ``core.outcome.compare``
(mean within max(one reference std, 5 %); pooled fragment masses by a two-sample KS test
at 5 %) and pass / FAIL. Exit status 1 when a variant fails a metric.

Variants (``VARIANTS``): a name, a change of the scene config before the build and a
change of the built EdemSim after it. ``half_dt`` (the reference at half the step, to show
the reference has converged), ``double_dt`` (2 dt, for the critical step of
core.edem.critical_dt), ``threads1`` / ``threads2``, ``fused`` / ``unfused``
(fuse_passes on / off; results bit-identical to the reference by design), ``sleep`` /
``nosleep`` (sleeping elements on / off, whatever the scene's ``sleep`` key says), and
``dt_x<F>`` for any factor F (``dt_x0.25,dt_x1.5``: how the outcome moves with the step).
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from destruction_sim.core import outcome, scene
from destruction_sim.pipeline import InProcess

POINT_JITTER = 0.01   # m, impact point shifted by up to this across the flight direction
SPEED_JITTER = 0.01   # 1, impactor speed scaled by up to 1 +- this


def _same(x):
    return x


def _nothing(sim):
    return None


@dataclass
class Variant:
    """configure(SceneConfig) -> SceneConfig before the build; setup(EdemSim) after it."""

    name: str
    configure: Callable = _same
    setup: Callable = _nothing
    description: str = ""


def _with(**kw):
    return lambda cfg: dataclasses.replace(cfg, **kw)


def _with_dt(factor, **kw):
    return lambda cfg: dataclasses.replace(cfg, dt=cfg.dt * factor, **kw)


def _fuse(on):
    def setup(sim):
        sim.fuse_passes = on
    return setup


def _sleep(on):
    def setup(sim):
        sim.sleep = on
    return setup


VARIANTS = {
    "reference": Variant("reference", setup=_sleep(False), description="full integration at the scene's dt"),
    "half_dt": Variant("half_dt", configure=_with_dt(0.5), setup=_sleep(False), description="the reference at dt / 2"),
    "double_dt": Variant("double_dt", configure=_with_dt(2.0, stability_safety=1.0), setup=_sleep(False),
                         description="the reference at 2 dt (EdemSim's stability_safety raised to 1 to allow it)"),
    "threads1": Variant("threads1", configure=_with(threads=1), description="EDEM on 1 thread"),
    "threads2": Variant("threads2", configure=_with(threads=2), description="EDEM on 2 threads"),
    "fused": Variant("fused", setup=_fuse(True), description="fuse_passes on"),
    "unfused": Variant("unfused", setup=_fuse(False), description="fuse_passes off"),
    "sleep": Variant("sleep", setup=_sleep(True), description="sleeping elements on (core/edem/activity.py)"),
    "nosleep": Variant("nosleep", setup=_sleep(False), description="sleeping elements off"),
}


def impactor_of(cfg) -> int:
    """Index of the object moving fastest at the start (the impactor)."""
    speeds = [float(np.linalg.norm(o.velocity)) for o in cfg.objects]
    if not speeds or max(speeds) <= 0:
        raise ValueError(f"scene '{cfg.name}': no object moves at the start, so there is no impactor to perturb")
    return int(np.argmax(speeds))


def perturbation(cfg, index: int, seed: int = 0, point: float = POINT_JITTER, speed: float = SPEED_JITTER):
    """(shift (3,) m, speed factor) of run ``index``: a shift across the impactor's flight
    direction, uniform in [-point, point] along two axes, and a factor 1 + U(-speed, speed)."""
    v = np.asarray(cfg.objects[impactor_of(cfg)].velocity, float)
    d = v / np.linalg.norm(v)
    a = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    rng = np.random.default_rng([int(seed), int(index)])
    u = rng.uniform(-point, point, 2)
    return u[0] * a + u[1] * b, 1.0 + rng.uniform(-speed, speed)


def apply_perturbation(sim, impactor: int, shift, factor) -> None:
    """Move the built impactor's elements by ``shift`` and scale their velocities (after the
    build, so an EDEM impactor keeps its packing)."""
    sl = sim.object_elements(impactor)
    s = sim.state
    s.pos[sl] += np.asarray(shift, float)
    s.vel[sl] *= float(factor)
    sim.freeze_initial()


def run_one(cfg, variant: Variant, index: int, seed: int = 0, duration: float | None = None,
            dust_resolution: int = 64) -> dict:
    """One perturbed run of ``variant``: its outcome metrics, plus 'wall_s' and 'dt'."""
    imp = impactor_of(cfg)
    shift, factor = perturbation(cfg, index, seed)
    c = variant.configure(copy.deepcopy(cfg))
    t0 = time.perf_counter()
    ip = InProcess(c, dust_resolution=dust_resolution)
    sim = ip.sim
    variant.setup(sim)
    apply_perturbation(sim, imp, shift, factor)
    e0 = sim.energy()["total"]
    frames = int(round((cfg.duration if duration is None else duration) * sim.frame_rate))
    sl = sim.object_elements(imp)
    d = np.asarray(cfg.objects[imp].velocity, float)
    d /= np.linalg.norm(d)

    def axial():
        el = np.arange(sl.start, sl.stop)
        return float(outcome.mean_velocity(sim.state.vel, sim.state.mass, el[sim.state.active[el] > 0]) @ d)

    v0 = axial()
    causes, hist = [], []
    for _ in range(frames):
        ev = ip.step()
        causes.append(ev.spring_breaks.cause)
        hist.append(axial())
    m = outcome.run_metrics(sim, np.concatenate(causes) if causes else [], ip.debris, ip.dust, energy0=e0,
                            impactor=imp, direction=d, impactor_history=hist, impactor_v0=v0)
    m.update(wall_s=time.perf_counter() - t0, dt=sim.dt, index=index, shift=[float(x) for x in shift],
             speed_factor=float(factor))
    return m


def ensemble(cfg, variant: Variant, runs: int, seed: int = 0, duration: float | None = None,
             dust_resolution: int = 64, log=None) -> list:
    """``runs`` perturbed runs (indices 0 .. runs - 1) of one variant."""
    out = []
    for i in range(int(runs)):
        m = run_one(cfg, variant, i, seed, duration, dust_resolution)
        if log:
            log(f"  {variant.name} run {i}: springs broken {m['springs_broken']:.0f}, fractured "
                f"{m['elements_fractured']:.0f}, hole {m['hole_area'] * 1e4:.1f} cm^2, impactor exit "
                f"{m['impactor_exit_velocity']:.3f} m/s, {m['wall_s']:.1f} s")
        out.append(m)
    return out


def judge(cfg, variants, runs: int = 10, seed: int = 0, duration: float | None = None, dust_resolution: int = 64,
          rel: float = 0.05, alpha: float = 0.05, log=None) -> dict:
    """The reference ensemble and one per variant; {'reference': runs, 'variants':
    {name: {'runs': ..., 'rows': [outcome.Row], 'passed': bool}}}."""
    if int(runs) < 2:
        raise ValueError(f"runs must be >= 2 (the reference needs a standard deviation), got {runs!r}")
    ref = ensemble(cfg, VARIANTS["reference"], runs, seed, duration, dust_resolution, log)
    res = {"reference": ref, "variants": {}}
    for v in variants:
        vr = ensemble(cfg, v, runs, seed, duration, dust_resolution, log)
        rows = outcome.compare(ref, vr, rel=rel, alpha=alpha)
        res["variants"][v.name] = {"runs": vr, "rows": rows, "passed": all(r.passed for r in rows)}
    return res


def _variant(name):
    """A variant of VARIANTS, or ``dt_x<F>``: the reference at F times the scene's dt (F > 0;
    a step above the scene's allowed dt is refused by the build, as in a run)."""
    if name in VARIANTS:
        return VARIANTS[name]
    if name.startswith("dt_x"):
        try:
            f = float(name[4:])
        except ValueError:
            f = -1.0
        if not (f > 0 and np.isfinite(f)):
            raise SystemExit(f"bench_outcome: variant {name!r}: the factor after dt_x must be a positive number")
        VARIANTS[name] = Variant(name, configure=_with_dt(f), setup=_sleep(False),
                                 description=f"the reference at {f:g} x dt")
        return VARIANTS[name]
    raise SystemExit(f"bench_outcome: unknown variant {name!r} (known: {', '.join(VARIANTS)}, dt_x<factor>)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="wall_ball", help="built-in scene name or scene file")
    ap.add_argument("--runs", type=int, default=10, help="perturbed runs per ensemble (default 10)")
    ap.add_argument("--variants", default="half_dt",
                    help="comma list (default half_dt; known: %s, dt_x<factor>)" % ", ".join(VARIANTS))
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: the scene's)")
    ap.add_argument("--seed", type=int, default=0, help="perturbation seed")
    ap.add_argument("--dust-resolution", type=int, default=64, help="dust grid cells along the longest side")
    ap.add_argument("--rel", type=float, default=0.05, help="relative tolerance on the means (default 0.05)")
    ap.add_argument("--alpha", type=float, default=0.05, help="KS test level (default 0.05)")
    ap.add_argument("--json", default=None, help="write runs and tables here")
    a = ap.parse_args(argv)
    path = a.scene if os.path.isfile(a.scene) else scene.scene_path(a.scene)
    cfg = scene.load_scene_file(path)
    variants = [_variant(v.strip()) for v in a.variants.split(",") if v.strip()]
    dur = cfg.duration if a.duration is None else a.duration
    print(f"# scene {cfg.name}: {a.runs} perturbed runs per ensemble (impact point +-{POINT_JITTER * 100:g} cm, "
          f"speed +-{SPEED_JITTER * 100:g} %), {dur:g} s each, load {os.getloadavg()[0]:.1f}", flush=True)
    res = judge(cfg, variants, a.runs, a.seed, dur, a.dust_resolution, a.rel, a.alpha,
                log=lambda s: print(s, flush=True))
    ok = True
    for name, v in res["variants"].items():
        print()
        print(outcome.format_table(v["rows"], f"## {cfg.name}: reference vs {name} ({VARIANTS[name].description})"))
        ok &= v["passed"]
    if a.json:
        doc = {"scene": cfg.name, "runs": a.runs, "duration": dur, "seed": a.seed, "argv": list(argv or sys.argv[1:]),
               "reference": res["reference"],
               "variants": {k: {"runs": v["runs"], "passed": v["passed"],
                                "rows": [dataclasses.asdict(r) for r in v["rows"]]}
                            for k, v in res["variants"].items()}}
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
