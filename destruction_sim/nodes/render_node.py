"""render_node: draws each frame headless (Sect. 3.4, 4.4) and publishes it compressed.

Thin: messages -> ``render.Renderer`` -> ``sensor_msgs/CompressedImage`` on
/render/image/compressed (image_transport's naming and ``format``; PNG or JPEG by
``image_format``, ``render.compressed``), the raw ``sensor_msgs/Image`` (rgb8) on
/render/image only with ``publish_raw``; optionally an MP4 (``video``) at the simulated speed
(``frame_rate`` / ``every_n_frames`` / ``slow_motion`` frames per second, the factor in the
file's metadata) and a PNG contact sheet of key frames (``contact_sheet``).

Inputs: /edem/element_geometry (latched: the cell meshes and springs, uploaded once),
/edem/spring_breaks (events: only the weight texels of the faces of a broken spring are
rewritten, as in the paper), /edem/element_states (the frame marker), and, when
``with_debris`` / ``with_dust`` are set, /debris/states and /dust/grid of the same frame:
frame k is drawn once all of them are in, then acked (offline lockstep).
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image

from destruction_sim_msgs.msg import (DebrisStates, DustGrid, ElementGeometry, ElementStates,
                                      SpringBreaks)

from destruction_sim.messages import conversions as cv
from destruction_sim.messages.msg_frames import RENDER_DEFAULTS, Drawer
from destruction_sim.render.compressed import encode
from destruction_sim.render.video import VideoWriter, contact_sheet, key_frame_indices, write_png

from .common import FrameAcker, FrameGate, declare, run_node, write_report
from .qos import MODES, qos_for

BREAKS = "/edem/spring_breaks"


COMPRESSED, RAW = "/render/image/compressed", "/render/image"
HELD_FRAMES = 64   # frames kept while a spawn's geometry is on its way (render_node._draw)


class RenderNode(Node):
    def __init__(self):
        super().__init__("render_node")
        mode = declare(self, "mode", "offline", "offline (acks each frame) or realtime", choices=MODES)
        D = RENDER_DEFAULTS
        self.width = declare(self, "width", D["width"], "pixels", 16, 8192)
        self.height = declare(self, "height", D["height"], "pixels", 16, 8192)
        self.fov = declare(self, "fov_y_deg", D["fov_y_deg"], "vertical field of view, degrees", 5.0, 150.0)
        self.azimuth = declare(self, "camera_azimuth_deg", D["camera_azimuth_deg"],
                               "orbit camera azimuth from +x, degrees", -360.0, 360.0)
        self.elevation = declare(self, "camera_elevation_deg", D["camera_elevation_deg"],
                                 "orbit camera elevation, degrees", -89.0, 89.0)
        self.eye = declare(self, "camera_eye", D["camera_eye"], "m, fixed camera position (with camera_target; "
                           "equal = orbit camera framing the scene)")
        self.target = declare(self, "camera_target", D["camera_target"], "m, fixed camera target")
        self.with_debris = declare(self, "with_debris", D["with_debris"], "wait for and draw /debris/states")
        self.with_dust = declare(self, "with_dust", D["with_dust"], "wait for and draw /dust/grid")
        self.every = declare(self, "every_n_frames", D["every_n_frames"], "draw every n-th frame (acks every frame)",
                             1, 10_000)
        self.image_format = declare(self, "image_format", D["image_format"],
                                    "/render/image/compressed: jpeg or png (lossless)", choices=("jpeg", "png"))
        self.jpeg_quality = declare(self, "jpeg_quality", D["jpeg_quality"], "JPEG quality (image_format jpeg)", 1, 95)
        self.publish_raw = declare(self, "publish_raw", D["publish_raw"], "also publish /render/image (rgb8, raw)")
        self.vertex_tolerance_px = declare(self, "vertex_tolerance_px", D["vertex_tolerance_px"],
                                           "pixels, cell vertices of an element that moved less are kept from the "
                                           "frame before (0: every frame drawn from its own message alone)", 0.0, 100.0)
        self.seal_tolerance_px = declare(self, "seal_tolerance_px", D["seal_tolerance_px"],
                                         "pixels, interior cell faces whose vertex copies agree to within this "
                                         "are not drawn (with vertex_tolerance_px > 0; 0: only exactly sealed faces)",
                                         0.0, 100.0)
        self.video = declare(self, "video", "", "write an MP4 here (empty: none)")
        self.frame_rate = declare(self, "frame_rate", 60.0, "simulated frames per second (the scene's)", 1.0, 10_000.0)
        self.slow_motion = declare(self, "slow_motion", 1.0, "MP4 slow-motion factor: 1 s simulated plays "
                                   "this many seconds (written into the file's metadata)", 0.01, 1000.0)
        self.video_fps = declare(self, "video_fps", 0.0, "frames per second of the MP4 (0: frame_rate / "
                                 "every_n_frames / slow_motion, the simulated speed)", 0.0, 10_000.0)
        if self.video_fps == 0.0:
            self.video_fps = self.frame_rate / self.every / self.slow_motion
        self.sheet = declare(self, "contact_sheet", "", "write a PNG contact sheet of key frames here")
        self.publish_image = declare(self, "publish_image", True, "publish /render/image/compressed")
        self.report_file = declare(self, "report_file", "", "JSON report written at exit")
        self.drawer = Drawer({k: getattr(self, a) for k, a in (
            ("width", "width"), ("height", "height"), ("fov_y_deg", "fov"), ("camera_azimuth_deg", "azimuth"),
            ("camera_elevation_deg", "elevation"), ("camera_eye", "eye"), ("camera_target", "target"),
            ("with_debris", "with_debris"), ("with_dust", "with_dust"), ("every_n_frames", "every"),
            ("image_format", "image_format"), ("jpeg_quality", "jpeg_quality"), ("publish_raw", "publish_raw"),
            ("vertex_tolerance_px", "vertex_tolerance_px"), ("seal_tolerance_px", "seal_tolerance_px"))})
        self.frames_drawn = 0
        self.frames_seen = 0
        self.frames_skipped = 0         # older than the geometry (see _draw)
        self._held: dict[int, dict] = {}   # newer than the geometry, until it comes
        self.times = []
        self.encode_times = []
        self.image_bytes = 0
        self.keep = []                  # frames kept for the contact sheet (subsampled)
        self.writer = None
        self.counts = {COMPRESSED: 0} | ({RAW: 0} if self.publish_raw else {})
        self.pending: dict[int, dict] = {}
        self.gate = FrameGate(self._on_states_complete, [BREAKS])
        self.pub = self.create_publisher(CompressedImage, COMPRESSED, qos_for("state", mode))
        self.pub_raw = self.create_publisher(Image, RAW, qos_for("state", mode)) if self.publish_raw else None
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self._on_geometry, qos_for("latched"))
        self.create_subscription(SpringBreaks, BREAKS, lambda m: self.gate.event(BREAKS, m), qos_for("event"))
        # after a restart: every spring broken before this node (re)joined
        self.create_subscription(SpringBreaks, "/edem/broken_springs", self._on_broken_so_far, qos_for("latched"))
        self.create_subscription(ElementStates, "/edem/element_states", self._on_states, qos_for("state", mode))
        if self.with_debris:
            self.create_subscription(DebrisStates, "/debris/states", lambda m: self._part(m, "debris"),
                                     qos_for("state", mode))
        if self.with_dust:
            self.create_subscription(DustGrid, "/dust/grid", lambda m: self._part(m, "dust"), qos_for("state", mode))
        self.acker = FrameAcker(self, enabled=(mode == "offline"))
        self._waiting: list = []

    # ------------------------------------------------------------------ inputs
    def _on_geometry(self, msg: ElementGeometry) -> None:
        first = self.drawer.renderer is None
        self.drawer.set_geometry(msg)
        if first:
            self.get_logger().info(f"renderer: {self.drawer.gl_renderer}, {self.width}x{self.height}")
        waiting, self._waiting = self._waiting, []
        for m in waiting:
            self._on_states(m)
        held, self._held = self._held, {}
        for f in sorted(held):
            self._draw(f, held[f])

    def _on_broken_so_far(self, msg: SpringBreaks) -> None:
        self.drawer.break_springs(cv.get(msg, "springs"))
        self.get_logger().info(f"{int(msg.count)} springs broken before frame {int(msg.frame) + 1} applied")

    def _on_states(self, msg: ElementStates) -> None:
        if self.drawer.renderer is None:
            self._waiting.append(msg)
            return
        self.gate.marker(int(msg.frame), msg, {BREAKS: int(msg.spring_breaks_in_frame)})

    def _on_states_complete(self, frame: int, msg: ElementStates, events: dict) -> None:
        # copy on write: frame k is drawn with k's springs even if k+1's breaks come in
        # while k still waits for its debris or dust
        for b in events[BREAKS]:
            self.drawer.break_springs(cv.get(b, "springs"))
        self.pending.setdefault(frame, {}).update(states=msg, intact=self.drawer.intact)
        self._try(frame)

    def _part(self, msg, key: str) -> None:
        self.pending.setdefault(int(msg.frame), {})[key] = msg
        self._try(int(msg.frame))

    def _try(self, frame: int) -> None:
        need = ["states", "intact"] + (["debris"] if self.with_debris else []) + (["dust"] if self.with_dust else [])
        parts = self.pending.get(frame, {})
        if not all(k in parts for k in need):
            return
        del self.pending[frame]
        for k in [k for k in self.pending if k < frame]:
            del self.pending[k]             # incomplete older frames (realtime drops) are skipped
        self._draw(frame, parts)

    # ------------------------------------------------------------------ draw
    def _draw(self, frame: int, parts: dict) -> None:
        st = parts["states"]
        lag = self.drawer.geometry_lag(st)
        if lag > 0:
            # a spawn's geometry is still on its way (another topic): drawn once it is here
            # (the newest HELD_FRAMES frames are kept: realtime mode does not wait)
            self._held[frame] = parts
            for k in sorted(self._held)[:-HELD_FRAMES]:
                del self._held[k]
            return
        self.frames_seen += 1
        if lag < 0:
            # from before a spawn whose geometry came first: it cannot be drawn with that one
            self.frames_skipped += 1
            self.get_logger().warning(f"frame {frame}: {int(st.count)} elements, the geometry has "
                                      f"{self.drawer.n_elements} (a spawn): not drawn")
            self.acker.ack(frame, st.header.stamp)
            return
        if frame % self.every == 0:
            t0 = time.perf_counter()
            img = self.drawer.draw(st, parts["intact"], parts.get("debris"), parts.get("dust"))
            self.times.append(time.perf_counter() - t0)
            self.frames_drawn += 1
            if self.publish_image:
                t1 = time.perf_counter()
                m = compressed_msg(img, st.header.stamp, self.image_format, self.jpeg_quality)
                self.encode_times.append(time.perf_counter() - t1)
                self.image_bytes += len(m.data)
                self.pub.publish(m)
                self.counts[COMPRESSED] += 1
            if self.pub_raw is not None:
                self.pub_raw.publish(image_msg(img, st.header.stamp))
                self.counts[RAW] += 1
            if self.video:
                if self.writer is None:
                    self.writer = VideoWriter(self.video, fps=self.video_fps, metadata=video_metadata(
                        self.slow_motion, self.frame_rate, self.every, self.video_fps))
                self.writer.write(img)
            if self.sheet:
                self.keep.append(img[::2, ::2].copy())
                if len(self.keep) > 64:
                    self.keep = self.keep[::2]
        self.acker.ack(frame, st.header.stamp)

    def report(self) -> dict:
        t = np.asarray(self.times) if self.times else np.zeros(1)
        e = np.asarray(self.encode_times) if self.encode_times else np.zeros(1)
        n = max(len(self.encode_times), 1)
        return {"frames_seen": self.frames_seen, "frames_drawn": self.frames_drawn,
                "frames_skipped": self.frames_skipped,
                "render_ms_median": float(np.median(t) * 1e3), "width": self.width, "height": self.height,
                "image_format": self.image_format, "encode_ms_median": float(np.median(e) * 1e3),
                "image_bytes_mean": self.image_bytes / n,
                "video": self.video if self.writer is not None else "",
                "video_fps": self.video_fps, "slow_motion": self.slow_motion,
                "published": dict(self.counts), "incomplete": self.incomplete()}

    def incomplete(self) -> dict[str, list[str]]:
        """{frame: the inputs it still lacks} for frames not drawn (a stalled lockstep's why)."""
        need = ["states"] + (["debris"] if self.with_debris else []) + (["dust"] if self.with_dust else [])
        out = {str(f): [k for k in need if k not in parts] for f, parts in sorted(self.pending.items())}
        out.update({str(f): [f"{BREAKS} events"] for f, _m, _e in self.gate.markers})
        if self._waiting:
            out["geometry"] = [f"{len(self._waiting)} frames wait for /edem/element_geometry"]
        return out

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.sheet and self.keep:
            idx = key_frame_indices(len(self.keep), 8)
            write_png(self.sheet, contact_sheet([self.keep[i] for i in idx], columns=4))
        rep = self.report()
        if rep["incomplete"]:
            self.get_logger().warning(f"frames never complete (inputs missing): {rep['incomplete']}")
        write_report(self.report_file, rep)
        self.drawer.release()


def compressed_msg(img: np.ndarray, stamp, fmt: str, quality: int) -> CompressedImage:
    f, data = encode(img, fmt, quality)
    m = CompressedImage(format=f)
    m.header.stamp = stamp
    m.header.frame_id = "camera"
    cv.put(m, "data", np.frombuffer(data, np.uint8))
    return m


def video_metadata(slow_motion: float, frame_rate: float, every: int, fps: float) -> dict:
    """MP4 metadata: how the video's time relates to the simulated time."""
    return {"comment": f"destruction_sim: slow_motion={slow_motion:g} (1 s simulated = {slow_motion:g} s of "
                       f"video); {frame_rate:g} Hz simulated, every {every} frame(s), {fps:g} fps",
            "slow_motion": f"{slow_motion:g}"}


def image_msg(img: np.ndarray, stamp) -> Image:
    h, w = img.shape[:2]
    m = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w)
    m.header.stamp = stamp
    m.header.frame_id = "camera"
    cv.put(m, "data", np.ascontiguousarray(img, dtype=np.uint8))
    return m


def main(args=None) -> int:
    return run_node(RenderNode, None, args)


if __name__ == "__main__":
    sys.exit(main())
