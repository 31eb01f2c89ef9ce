"""`dsim render BAG`: re-render a recorded run offline from the bag alone.

Contract
--------
``render_bag(bag, out_dir, scene_yaml=None, ...)`` reads the element geometry, element
states, spring breaks, broken-springs snapshots, debris states and dust grids of the bag,
assembles frame k exactly as render_node does (springs broken in frames <= k, the debris
and dust of frame k; a frame whose parts are missing is skipped) and draws it through
``messages.msg_frames.Drawer``, the node's own code path. The render settings come from the
scene the recorder stored in the bag (MCAP metadata ``destruction_sim``, written by
``dsim run``) or from ``scene_yaml``; their render_node section, as the live node read it.
Writes ``render.mp4`` (at the simulated speed: the scene's ``frame_rate`` / ``every_n_frames``
frames per second, unless ``video_fps`` is given), ``contact_sheet.png`` and, with
``png_every``, ``frames/NNNNNN.png``. With ``compare`` it checks each image against the
bag's recorded image of the same stamp and reports how many were compared and how many
differ: ``/render/image/compressed`` (PNG: the decoded pixels, JPEG: the bytes of our image
encoded with the scene's ``jpeg_quality``), or else the raw ``/render/image`` (the pixels).
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import yaml
from mcap.reader import make_reader

from destruction_sim.bag.reader import BagReader
from destruction_sim.messages import conversions as cv
from destruction_sim.render.compressed import decode, encode
from destruction_sim.render.video import VideoWriter, contact_sheet, key_frame_indices, write_png

from .errors import CliError

__all__ = ["render_bag", "scene_from_bag"]

COMPRESSED, RAW = "/render/image/compressed", "/render/image"
TOPICS = ("/edem/element_geometry", "/edem/element_states", "/edem/spring_breaks", "/edem/broken_springs",
          "/debris/states", "/dust/grid", COMPRESSED, RAW)


def scene_from_bag(bag: Path) -> str | None:
    """The scene YAML text ``dsim run`` stored in the bag, or None."""
    from destruction_sim.nodes.bag_recorder import SCENE_METADATA  # deferred: rclpy (~1 s to import)
    for f in sorted(Path(bag).glob("*.mcap")) if Path(bag).is_dir() else [Path(bag)]:
        try:
            with open(f, "rb") as fh:
                for m in make_reader(fh).iter_metadata():
                    if m.name == SCENE_METADATA and "scene_yaml" in m.metadata:
                        return m.metadata["scene_yaml"]
        except Exception:  # noqa: BLE001 - a damaged file: no stored scene (the caller says so)
            continue
    return None


def render_params(scene_yaml: str) -> dict:
    doc = yaml.safe_load(scene_yaml) or {}
    sec = doc.get("render_node", doc.get("/render_node", {})) or {}
    return dict(sec.get("ros__parameters", {}) or {})


def scene_frame_rate(scene_yaml: str, default: float = 60.0) -> float:
    """edem_node's ``frame_rate`` in the scene YAML (simulated frames per second)."""
    doc = yaml.safe_load(scene_yaml) or {}
    sec = doc.get("edem_node", doc.get("/edem_node", {})) or {}
    return float((sec.get("ros__parameters", {}) or {}).get("frame_rate", default))


def _digest(a) -> bytes:
    return hashlib.blake2b(bytes(a), digest_size=16).digest()


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class _Replay:
    """render_node's frame assembly over a bag's messages, in the bag's order: frame k is
    drawn once its states (and debris, dust, breaks as the settings need) are in; older
    incomplete frames are skipped. Collects the video, the contact sheet and the stats."""

    def __init__(self, drawer, st, out, need, ref_jpeg, options):
        self.drawer, self.st, self.out = drawer, st, out
        self.need_debris, self.need_dust = need
        self.ref_jpeg = ref_jpeg                  # None: no comparison; else the bag's images are JPEG
        self.png_every, self.video_fps, self.progress = options
        self.breaks: dict[int, list] = {}         # frame -> springs broken in it, not yet applied
        self.parts: dict[int, dict] = {}
        self.recorded: dict[int, bytes] = {}      # stamp -> digest of the bag's image (see compare)
        self.drawn: dict[int, bytes] = {}         # stamp -> digest of our image
        self.writer = None
        self.keep, self.times = [], []
        self.stats = {"frames_drawn": 0, "frames_skipped": 0, "compared": 0, "mismatched": 0}
        self.done = -1

    def complete(self, k: int) -> bool:
        p = self.parts[k]
        return "states" in p and (not self.need_debris or "debris" in p) and (not self.need_dust or "dust" in p) \
            and (int(p["states"].spring_breaks_in_frame) == 0 or k in self.breaks)

    def try_frame(self, k: int) -> None:
        if k not in self.parts or not self.complete(k):
            return
        for j in [j for j in self.parts if j < k]:
            del self.parts[j]
            self.stats["frames_skipped"] += 1
        p = self.parts.pop(k)
        for f in sorted(x for x in self.breaks if x <= k):
            self.drawer.break_springs(np.concatenate(self.breaks.pop(f)))
        self.done = k
        if k % int(self.st["every_n_frames"]):
            return
        if self.drawer.geometry_lag(p["states"]) != 0:
            self.stats["frames_skipped"] += 1   # recorded across a spawn, on the other side of its geometry
            return
        self.draw(k, p)

    def draw(self, k: int, p: dict) -> None:
        t0 = time.perf_counter()
        img = self.drawer.draw(p["states"], self.drawer.intact, p.get("debris"), p.get("dust"))
        self.times.append(time.perf_counter() - t0)
        self.stats["frames_drawn"] += 1
        if self.writer is None:
            self.writer = VideoWriter(self.out / "render.mp4", fps=self.video_fps)
        self.writer.write(img)
        self.keep.append(img[::2, ::2].copy())
        if len(self.keep) > 64:
            self.keep[:] = self.keep[::2]
        if self.png_every and (self.stats["frames_drawn"] - 1) % self.png_every == 0:
            write_png(self.out / "frames" / f"{k:06d}.png", img)
        if self.ref_jpeg is not None:
            mine = encode(img, "jpeg", int(self.st["jpeg_quality"]))[1] if self.ref_jpeg else img.tobytes()
            self.drawn[_stamp_ns(p["states"].header)] = _digest(mine)
        if self.progress and self.stats["frames_drawn"] % 50 == 0:
            self.progress(f"  rendered {self.stats['frames_drawn']} frames (frame {k})")

    def take(self, topic: str, msg) -> None:
        """One message of the bag, in its order."""
        if topic == "/edem/element_geometry":
            self.drawer.set_geometry(msg)
        elif topic == "/edem/broken_springs":
            self.drawer.break_springs(cv.get(msg, "springs"))
        elif topic == "/edem/spring_breaks":
            if int(msg.frame) > self.done:
                self.breaks.setdefault(int(msg.frame), []).append(np.asarray(cv.get(msg, "springs"), np.int64))
        elif topic == RAW:
            self.recorded[_stamp_ns(msg.header)] = _digest(msg.data)
        elif topic == COMPRESSED:
            self.recorded[_stamp_ns(msg.header)] = _digest(msg.data) if "jpeg" in msg.format.lower() else \
                _digest(decode(msg.format, bytes(msg.data)).tobytes())
        else:
            k = int(msg.frame)
            if k <= self.done:
                return
            key = {"/edem/element_states": "states", "/debris/states": "debris", "/dust/grid": "dust"}[topic]
            self.parts.setdefault(k, {})[key] = msg
            if self.drawer.renderer is not None:
                for j in sorted(self.parts):
                    self.try_frame(j)

    def finish(self, ref_topic: str | None) -> dict:
        """Draw what is complete, close the video, write the contact sheet; the stats."""
        for j in sorted(self.parts):
            self.try_frame(j)
        stats, st = self.stats, self.st
        stats["frames_skipped"] += len(self.parts)
        if ref_topic is not None:
            stats["compared_with"] = ref_topic
            both = set(self.drawn) & set(self.recorded)
            stats["compared"] = len(both)
            stats["mismatched"] = sum(self.drawn[t] != self.recorded[t] for t in both)
            stats["recorded_images"] = len(self.recorded)
        if self.writer is not None:
            self.writer.close()
        if self.keep:
            idx = key_frame_indices(len(self.keep), 8)
            write_png(self.out / "contact_sheet.png", contact_sheet([self.keep[i] for i in idx], columns=4))
        stats.update(width=int(st["width"]), height=int(st["height"]), gl_renderer=self.drawer.gl_renderer,
                     render_ms_median=float(np.median(self.times) * 1e3) if self.times else None,
                     video=str(self.out / "render.mp4") if self.writer is not None else None)
        self.drawer.release()
        (self.out / "render.json").write_text(json.dumps(stats, indent=2) + "\n")
        return stats


def render_bag(bag, out_dir, scene_yaml: str | None = None, png_every: int = 0, compare: bool = False,
               video_fps: float | None = None, progress=print) -> dict:
    # deferred: rclpy and the message types take ~1 s to import; other dsim commands start without them
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage, Image  # deferred: as above
    from destruction_sim_msgs.msg import (DebrisStates, DustGrid, ElementGeometry,  # deferred: as above
                                          ElementStates, SpringBreaks)
    # deferred: the renderer and the dust kernels (numba) load in seconds
    from destruction_sim.messages.msg_frames import Drawer, settings

    bag, out = Path(bag), Path(out_dir)
    text = scene_yaml if scene_yaml is not None else scene_from_bag(bag)
    if text is None:
        raise ValueError(f"{bag}: no scene stored in the bag (recorded without dsim run?); give --scene FILE.yaml")
    st = settings(render_params(text))
    if video_fps is None:
        video_fps = scene_frame_rate(text) / int(st["every_n_frames"])
    reader = BagReader(bag)
    topics = reader.topics()
    if "/edem/element_geometry" not in topics or "/edem/element_states" not in topics:
        raise ValueError(f"{bag}: needs /edem/element_geometry and /edem/element_states to render")
    need = (bool(st["with_debris"]) and "/debris/states" in topics, bool(st["with_dust"]) and "/dust/grid" in topics)
    types = {"/edem/element_geometry": ElementGeometry, "/edem/element_states": ElementStates,
             "/edem/spring_breaks": SpringBreaks, "/edem/broken_springs": SpringBreaks,
             "/debris/states": DebrisStates, "/dust/grid": DustGrid, COMPRESSED: CompressedImage, RAW: Image}
    # the images compared: the compressed ones when the bag has them, else the raw ones
    ref_topic = COMPRESSED if COMPRESSED in topics else RAW
    ref_jpeg = False
    if compare and ref_topic == COMPRESSED:       # the format of the first image tells how to compare
        for m in reader.messages(topics=[COMPRESSED]):
            ref_jpeg = "jpeg" in deserialize_message(m.data, CompressedImage).format.lower()
            break
    out.mkdir(parents=True, exist_ok=True)
    if png_every:
        (out / "frames").mkdir(exist_ok=True)
    rep = _Replay(Drawer(st), st, out, need, ref_jpeg if compare else None, (png_every, video_fps, progress))
    want = [t for t in TOPICS if t in topics and ((compare and t == ref_topic) or t not in (COMPRESSED, RAW))]
    for m in reader.messages(topics=want):
        rep.take(m.topic, deserialize_message(m.data, types[m.topic]))
    return rep.finish(ref_topic if compare else None)


def cmd_render(args) -> int:
    scene = None
    if args.scene:
        try:
            scene = Path(args.scene).read_text()
        except OSError as e:
            raise CliError(f"--scene {args.scene}: {e.strerror or e}") from None
    out = Path(args.out or (Path(args.bag).resolve().parent / "rerender"))
    print(f"dsim: re-rendering {args.bag} into {out}", flush=True)
    try:
        s = render_bag(args.bag, out, scene, png_every=args.png_every, compare=args.compare)
    except (ValueError, OSError) as e:
        raise CliError(str(e)) from None
    print(f"dsim: {s['frames_drawn']} frames drawn ({s['frames_skipped']} incomplete skipped), "
          f"{s['width']}x{s['height']}, median {s['render_ms_median'] or 0:.1f} ms/frame; {s['video']}")
    if args.compare:
        print(f"dsim: compared with the bag's {s['compared_with']} ({s['recorded_images']} images): "
              f"{s['compared']} frames compared, {s['mismatched']} differ")
        if s["compared"] == 0 or s["mismatched"]:
            return 1
    return 0

