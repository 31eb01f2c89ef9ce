"""Frame-time benchmark of the renderer (the paper's Table 1a resolutions) on whatever GL the
EGL context gives (Mesa llvmpipe on the CPU here).

Usage: python -m destruction_sim.bench.bench_render [--frames N] [--sizes 320x180,640x360,...] [--debris D]
                                    [--dust N] [--no-detail] [--json out.json] [--diff-dir DIR]
       python -m destruction_sim.bench.bench_render --bag RUN/bag [--sizes 640x360,1280x720]   (a recorded run)
       python -m destruction_sim.bench.bench_render --topic-rates RUN/bag [--json out.json]  (MB per simulated second:
                                    the file, each topic as recorded, each field of the per-frame types)

Scene: a 2048-element wall, box 1.0 x 0.08 x 1.0 m (standing on the floor), random centres,
r = 0.017 m, every element jittered and a quarter of the springs broken (so eq. (8) and the
weight texture do real work); debris: D pieces of random source elements (default 2000);
dust: an N^3 grid (default 64) with a plume in front of the wall and a detail field, in float16
as a DustGrid message carries them.
Prints per configuration and resolution the median frame time, fps and each pass's share, for
the fast path (``RenderParams()``) and the previous renderer (``RenderParams.previous()``), their
frames alternated in one process; and the fast path's per-pixel difference from the full-detail
path (``RenderParams.full_detail()``) at the same resolution (difference images x8 in --diff-dir).
Times are wall-clock with glFinish after every pass (RenderParams.sync_timings).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from destruction_sim.bag.reader import BagReader
from destruction_sim.cli.render_bag import render_params, scene_frame_rate, scene_from_bag
from destruction_sim.core.cells import compute_cells
from destruction_sim.core.dust.sim import to_float16
from destruction_sim.messages import conversions as cv
from destruction_sim.messages.msg_frames import Drawer, settings
from destruction_sim.render.camera import Camera
from destruction_sim.render.renderer import DebrisFrame, DustFrame, Renderer, RenderParams
from destruction_sim.render.video import write_png

PASSES = ("upload", "meshes", "debris", "dust_light", "dust", "readback")


def box_mesh(lo, hi):
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])], float)
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


def wall_scene(n=2048, size=(1.0, 0.08, 1.0), seed=0):
    rng = np.random.default_rng(seed)
    hi = np.asarray(size, float)
    c = rng.uniform(0.005, hi - 0.005, (n, 3))
    s = Delaunay(c).simplices
    e = np.unique(np.sort(np.concatenate([s[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]), axis=1), axis=0)
    v, t = box_mesh((0, 0, 0), hi)
    return compute_cells(c, v, t, e), e


def quality(r, pos, quat, kw, diff_dir, tag):
    """The fast path's frame against the full-detail path's, same renderer and resolution."""
    r.params = RenderParams.full_detail()
    full = r.render(pos, quat, **kw)
    r.params = RenderParams()
    fast = r.render(pos, quat, **kw)
    d = np.abs(fast.astype(np.int16) - full.astype(np.int16)).max(axis=2)
    if diff_dir:
        os.makedirs(diff_dir, exist_ok=True)
        write_png(os.path.join(diff_dir, f"{tag}_full.png"), full)
        write_png(os.path.join(diff_dir, f"{tag}_fast.png"), fast)
        write_png(os.path.join(diff_dir, f"{tag}_diff_x8.png"), np.clip(8 * d, 0, 255).astype(np.uint8))
    return {"pct_over_24": float(100 * (d > 24).mean()), "mean": float(d.mean()), "max": int(d.max())}


def bench_bag(bag, sizes, every=1):
    """A recorded run (``dsim run``) re-drawn through render_node's own drawing code
    (msg_frames.Drawer) by the fast path and the previous renderer, frame after frame in turn;
    returns one row per size and path with the median ms per frame."""
    # deferred: rclpy and the message types take ~1 s to import; the synthetic benches run without them
    from rclpy.serialization import deserialize_message
    from destruction_sim_msgs.msg import (DebrisStates, DustGrid, ElementGeometry,  # deferred: as above
                                          ElementStates, SpringBreaks)
    types = {"/edem/element_geometry": ElementGeometry, "/edem/element_states": ElementStates,
             "/edem/spring_breaks": SpringBreaks, "/debris/states": DebrisStates, "/dust/grid": DustGrid}
    geometry, frames = None, {}
    for m in BagReader(bag).messages(topics=list(types)):
        msg = deserialize_message(m.data, types[m.topic])
        if m.topic == "/edem/element_geometry":
            # a spawn republishes it with more elements: the frames after it are drawn with it
            geometry = msg
            continue
        if m.topic == "/edem/element_states" and geometry is not None:
            frames.setdefault(int(msg.frame), {"breaks": []})["geometry"] = geometry
        key = {"/edem/element_states": "states", "/debris/states": "debris", "/dust/grid": "dust",
               "/edem/spring_breaks": "breaks"}[m.topic]
        f = frames.setdefault(int(msg.frame), {"breaks": []})
        f["breaks"].append(msg) if key == "breaks" else f.__setitem__(key, msg)
    base = settings(render_params(scene_from_bag(bag) or ""))
    rows = []
    for w, h in sizes:
        drawers = {name: Drawer(base | {"width": w, "height": h}) for name in ("fast", "previous")}
        params = {"fast": RenderParams(), "previous": RenderParams.previous()}
        times = {k: [] for k in drawers}
        passes = {k: [] for k in drawers}
        shown = None
        for i, k in enumerate(sorted(frames)[::every]):
            f = frames[k]
            if "states" not in f or "geometry" not in f:
                continue
            if f["geometry"] is not shown:
                shown = f["geometry"]
                for name, d in drawers.items():
                    if d.renderer is None:
                        d.set_geometry(shown)
                        d.renderer.params = params[name]
                    else:
                        with d.renderer.ctx:
                            d.set_geometry(shown)
            order = list(drawers) if i % 2 == 0 else list(drawers)[::-1]
            for name in order:
                d = drawers[name]
                for b in f["breaks"]:
                    d.break_springs(cv.get(b, "springs"))
                t0 = time.perf_counter()
                with d.renderer.ctx:     # each Drawer has its own GL context: make it current (moderngl does not)
                    d.draw(f["states"], d.intact, f.get("debris"), f.get("dust"))
                times[name].append((time.perf_counter() - t0) * 1e3)
                passes[name].append(dict(d.renderer.last_timings))
        for name, d in drawers.items():
            t = np.asarray(times[name][1:])      # the first frame compiles the shaders
            parts = {p: round(float(np.median([tm.get(p, 0.0) for tm in passes[name][1:]])), 2)
                     for p in passes[name][-1]}
            rows.append({"size": f"{w}x{h}", "path": name, "frames": len(t), "ms_median": float(np.median(t)),
                         "ms_p90": float(np.percentile(t, 90)), "ms_max": float(t.max()), "passes_median": parts})
            d.renderer.ctx.__enter__()   # current while its objects go; no __exit__: the release ends it
            d.release()
    return rows


PER_FIELD = ("/edem/element_states", "/dust/grid", "/debris/states")   # --topic-rates: cost of each field


def _field_bytes(msg) -> dict:
    """{field: bytes} of a deserialized message's array fields (numpy, array.array, bytes)."""
    out = {}
    for f in msg.get_fields_and_field_types():
        v = getattr(msg, f)
        if hasattr(v, "tobytes"):
            out[f] = v.tobytes()
        elif isinstance(v, (bytes, bytearray)):
            out[f] = bytes(v)
        elif isinstance(v, list) and v and isinstance(v[0], bytes):   # uint8[] read as a list of bytes
            out[f] = b"".join(v)
    return out


def topic_rates(bag, frame_rate=None, chunk=768 * 1024, level=3, frame_topic="/edem/element_states"):
    """MB per simulated second of a recorded run (``dsim run``): the .mcap file itself, each topic
    as the recorder stores it, and each array field of the per-frame types.

    Topics: the messages, in file order, are cut into chunks the way the recorder cuts them (closed
    after each ``frame_topic`` message, the flush before an offline ack, or once over ``chunk``
    bytes), and each topic's part of each chunk is compressed alone with zstd at ``level`` (the
    writer's), so the shares add up to about the file (the rest: MCAP records, indexes, summary).
    Compressing a topic over many frames instead (as bench_render did before) underestimates the
    file by ~15 %: JPEG frames and resting debris repeat across frames, but a chunk holds one frame.
    Fields: each field's bytes of each message compressed alone (what each field costs within one
    frame's chunk). Simulated seconds: ``frame_topic`` messages / the scene's ``frame_rate`` (the
    scene stored in the bag; 60 Hz without one, or ``frame_rate``)."""
    import zstandard  # deferred: only --topic-rates needs it
    from rclpy.serialization import deserialize_message  # deferred: rclpy takes ~1 s to import
    from destruction_sim.nodes.bag_recorder import import_type  # deferred: as above

    reader = BagReader(bag)
    topics = reader.topics()
    if frame_topic not in topics:
        raise ValueError(f"{bag}: no {frame_topic} messages, cannot tell the simulated time")
    if frame_rate is None:
        scene = scene_from_bag(bag)
        frame_rate = scene_frame_rate(scene) if scene else 60.0
    if not frame_rate > 0:
        raise ValueError(f"frame_rate must be > 0, got {frame_rate!r}")
    z = zstandard.ZstdCompressor(level=level)
    types = {t: import_type(topics[t].type) for t in PER_FIELD if t in topics}
    raw, packed, count, fields = {}, {}, {}, {}
    open_chunk: dict[str, list] = {}
    size = 0

    def close():
        nonlocal size
        for t, parts in open_chunk.items():
            packed[t] = packed.get(t, 0) + len(z.compress(b"".join(parts)))
        open_chunk.clear()
        size = 0

    for m in reader.messages():
        data = bytes(m.data)
        raw[m.topic] = raw.get(m.topic, 0) + len(data)
        count[m.topic] = count.get(m.topic, 0) + 1
        open_chunk.setdefault(m.topic, []).append(data)
        size += len(data)
        if m.topic in types:
            for f, b in _field_bytes(deserialize_message(data, types[m.topic])).items():
                r = fields.setdefault((m.topic, f), [0, 0])
                r[0] += len(b)
                r[1] += len(z.compress(b))
        if m.topic == frame_topic or size > chunk:
            close()
    close()
    sim_s = count[frame_topic] / float(frame_rate)
    files = sorted(Path(bag).glob("*.mcap")) if Path(bag).is_dir() else [Path(bag)]
    rows = [{"topic": t, "messages": count[t], "raw_MB_per_s": raw[t] / sim_s / 1e6,
             "zstd_MB_per_s": packed[t] / sim_s / 1e6} for t in raw]
    frows = [{"topic": t, "field": f, "raw_MB_per_s": r / sim_s / 1e6, "zstd_MB_per_s": c / sim_s / 1e6}
             for (t, f), (r, c) in fields.items()]
    return {"sim_s": sim_s, "frame_rate": float(frame_rate), "level": level,
            "file_MB_per_s": sum(f.stat().st_size for f in files) / sim_s / 1e6,
            "topics": sorted(rows, key=lambda r: -r["zstd_MB_per_s"]),
            "fields": sorted(frows, key=lambda r: (r["topic"], -r["zstd_MB_per_s"]))}


def print_topic_rates(bag, res) -> None:
    print(f"{bag}: {res['sim_s']:.3f} s simulated ({res['frame_rate']:g} Hz frames); zstd level {res['level']}, "
          "a chunk per frame as recorded")
    for r in res["topics"]:
        print(f"{r['topic']:28s} {r['messages']:5d} msgs  serialized {r['raw_MB_per_s']:8.2f} MB/s  "
              f"zstd {r['zstd_MB_per_s']:7.2f} MB/s")
    print(f"{'sum of topics':28s} {'':10s}  serialized {sum(r['raw_MB_per_s'] for r in res['topics']):8.2f} MB/s  "
          f"zstd {sum(r['zstd_MB_per_s'] for r in res['topics']):7.2f} MB/s")
    print(f"{'bag file (.mcap)':28s} {'':10s}  {'':20s}  file {res['file_MB_per_s']:7.2f} MB/s")
    print("fields (each message's field compressed alone):")
    for r in res["fields"]:
        if r["zstd_MB_per_s"] >= 0.005:
            print(f"  {r['topic']:24s} {r['field']:20s} serialized {r['raw_MB_per_s']:8.2f} MB/s  "
                  f"zstd {r['zstd_MB_per_s']:7.2f} MB/s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--sizes", default="320x180,640x360,960x540,1280x720")
    ap.add_argument("--elements", type=int, default=2048)
    ap.add_argument("--debris", type=int, default=2000)
    ap.add_argument("--dust", type=int, default=64)
    ap.add_argument("--no-detail", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--diff-dir", help="write fast / full-detail images and their difference (x8) here")
    ap.add_argument("--bag", help="instead of the stress scene: re-draw this recorded run (dsim run) through "
                                  "render_node's drawing code, fast path and previous renderer in turn")
    ap.add_argument("--topic-rates", metavar="BAG", help="only print MB per simulated second of a recorded run: "
                                                         "the file, each topic as recorded, each field")
    a = ap.parse_args(argv)
    if a.topic_rates:
        res = topic_rates(a.topic_rates)
        print_topic_rates(a.topic_rates, res)
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"bag": a.topic_rates} | res, f, indent=1)
        return
    if a.bag:
        rows = bench_bag(a.bag, [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")])
        for r in rows:
            print(f"{r['size']:>9} {r['path']:>8} median {r['ms_median']:7.1f} ms/frame  p90 {r['ms_p90']:7.1f}  "
                  f"max {r['ms_max']:7.1f}  ({r['frames']} frames)  passes: "
                  + ", ".join(f"{k} {v:.1f}" for k, v in r["passes_median"].items()))
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"bag": a.bag, "rows": rows}, f, indent=1)
        return

    t0 = time.perf_counter()
    g, springs = wall_scene(a.elements)
    t_cells = time.perf_counter() - t0
    n = g.n_elements
    rng = np.random.default_rng(1)
    pos = g.centres + rng.normal(0, 0.001, (n, 3))
    quat = Rotation.from_rotvec(rng.normal(0, 0.02, (n, 3))).as_quat()
    intact = rng.random(len(springs)) > 0.25
    nd = a.debris
    debris = DebrisFrame(positions=rng.uniform([0.0, -0.4, 0.01], [1.0, 0.0, 0.3], (nd, 3)),
                         orientations=Rotation.random(nd, random_state=2).as_quat(),
                         sizes=rng.uniform(0.004, 0.02, nd), source_elements=rng.integers(0, n, nd))
    m = a.dust
    h = 1.6 / m
    origin = np.array([-0.3, -0.9, 0.0])
    cc = origin + (np.arange(m) + 0.5)[:, None] * h
    x, y, z = np.meshgrid(cc[:, 0], cc[:, 1], cc[:, 2], indexing="ij")
    rho = (0.004 * np.exp(-(((x - 0.5) / 0.35) ** 2 + ((y + 0.25) / 0.25) ** 2 + ((z - 0.25) / 0.3) ** 2))
           ).astype(np.float32)
    rho[rho < 1e-5] = 0
    coords = None if a.no_detail else (np.indices((m, m, m)).astype(np.float32) + rng.normal(0, 0.3, (3, m, m, m)).astype(np.float32))
    # as a DustGrid message carries it (dust_node's float16 density, x fastest; the detail
    # float16 (nz, ny, nx, 3)) and render_node hands it over: the renderer uploads it as it is
    dens = to_float16(np.ascontiguousarray(rho.T)).T
    detail = None if coords is None else to_float16(np.ascontiguousarray(coords.transpose(3, 2, 1, 0))).transpose(3, 2, 1, 0)
    dust = DustFrame(dens, origin=origin, cell_size=h, detail=detail)
    radii = np.full(n, 0.017)

    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    all_intact = np.ones(len(springs), bool)
    configs = [("intact", {"springs_intact": all_intact}), ("meshes", {"springs_intact": intact}),
               ("+debris", {"debris": debris, "springs_intact": intact}),
               ("+dust", {"debris": debris, "dust": dust, "springs_intact": intact})]
    drawn = {}
    rows = []
    renderer_name = None
    paths = {"fast": RenderParams(), "previous": RenderParams.previous()}
    for w, hgt in sizes:
        r = Renderer(w, hgt, params=RenderParams())
        renderer_name = r.gl_renderer
        t1 = time.perf_counter()
        r.set_geometry(g, springs, radii=radii)
        t_set = time.perf_counter() - t1
        r.camera = Camera.frame_bounds((0, -0.4, 0), (1.0, 0.08, 1.0), aspect=w / hgt, elevation_deg=15.0)
        t1 = time.perf_counter()
        nt = r.update_springs(intact)
        r.update_springs(np.ones(len(springs), bool))
        t_upd = time.perf_counter() - t1
        for name, kw in configs:
            times = {k: [] for k in paths}
            for k, prm in paths.items():     # warm-up (shader JIT in llvmpipe)
                r.params = prm
                r.render(pos, quat, **kw)
            for _ in range(a.frames):        # alternated: the machine's load hits both alike
                for k, prm in paths.items():
                    r.params = prm
                    r.render(pos, quat, **kw)
                    times[k].append(dict(r.last_timings))
            drawn[name] = r.n_drawn_triangles
            for k in paths:
                tot = np.median([t["total"] for t in times[k]])
                share = {p: float(np.median([t[p] for t in times[k]])) for p in PASSES}
                rows.append({"size": f"{w}x{hgt}", "config": name, "path": k, "ms": float(tot), "fps": 1e3 / tot,
                             "passes_ms": share})
            rows[-2]["speedup"] = rows[-1]["ms"] / rows[-2]["ms"]
            rows[-2]["vs_full_detail"] = quality(r, pos, quat, kw, a.diff_dir, f"{w}x{hgt}_{name}")
        r.release()

    print(f"GL: {renderer_name}; elements {n}, vertices {g.vertex_positions.shape[0]}, faces {len(g.face_normals)}, "
          f"springs {len(springs)} (25% broken: {nt} weight texels written in {t_upd * 1e3:.1f} ms), debris {nd}, "
          f"dust {m}^3{'' if detail is not None else ' (no detail)'}; cells {t_cells:.1f} s, "
          f"set_geometry {t_set * 1e3:.0f} ms; median of {a.frames} frames")
    print(f"triangles {r.n_triangles}; drawn after culling sealed faces: "
          + ", ".join(f"{k} {v}" for k, v in drawn.items()) + "  ('intact' = all springs intact, the others 25% broken)")
    hdr = (f"{'size':>9} {'config':>8} {'path':>8} {'ms':>8} {'fps':>6} | " + " ".join(f"{p:>10}" for p in PASSES)
           + " | x prev | vs full detail: % > 24, mean")
    print(hdr)
    print("-" * len(hdr))
    for row in rows:
        sh = " ".join(f"{row['passes_ms'][p]:8.1f}ms" for p in PASSES)
        extra = ""
        if "speedup" in row:
            q = row["vs_full_detail"]
            extra = f" | {row['speedup']:6.2f} | {q['pct_over_24']:.3f} %, {q['mean']:.3f}"
        print(f"{row['size']:>9} {row['config']:>8} {row['path']:>8} {row['ms']:8.1f} {row['fps']:6.1f} | {sh}{extra}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"renderer": renderer_name, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
