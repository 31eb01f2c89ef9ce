"""render_node: draws each frame headless (Sect. 3.4, 4.4) and publishes it as an Image.

Thin: messages -> ``render.Renderer`` -> ``sensor_msgs/Image`` (rgb8) on /render/image,
optionally an MP4 (``video``) and a PNG contact sheet of key frames (``contact_sheet``).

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
from sensor_msgs.msg import Image

from destruction_sim_msgs.msg import (DebrisStates, DustGrid, ElementGeometry, ElementStates,
                                      SpringBreaks)

from . import conversions as cv
from .common import FrameAcker, FrameGate, declare, run_node, write_report
from .qos import MODES, qos_for

BREAKS = "/edem/spring_breaks"


class RenderNode(Node):
    def __init__(self):
        super().__init__("render_node")
        mode = declare(self, "mode", "offline", "offline (acks each frame) or realtime", choices=MODES)
        self.width = declare(self, "width", 640, "pixels", 16, 8192)
        self.height = declare(self, "height", 360, "pixels", 16, 8192)
        self.fov = declare(self, "fov_y_deg", 40.0, "vertical field of view, degrees", 5.0, 150.0)
        self.azimuth = declare(self, "camera_azimuth_deg", -60.0, "orbit camera azimuth from +x, degrees",
                               -360.0, 360.0)
        self.elevation = declare(self, "camera_elevation_deg", 20.0, "orbit camera elevation, degrees",
                                 -89.0, 89.0)
        self.eye = declare(self, "camera_eye", [0.0, 0.0, 0.0], "m, fixed camera position (with camera_target; "
                           "equal = orbit camera framing the scene)")
        self.target = declare(self, "camera_target", [0.0, 0.0, 0.0], "m, fixed camera target")
        self.with_debris = declare(self, "with_debris", True, "wait for and draw /debris/states")
        self.with_dust = declare(self, "with_dust", True, "wait for and draw /dust/grid")
        self.every = declare(self, "every_n_frames", 1, "draw every n-th frame (acks every frame)", 1, 10_000)
        self.video = declare(self, "video", "", "write an MP4 here (empty: none)")
        self.video_fps = declare(self, "video_fps", 30.0, "frames per second of the MP4", 1.0, 240.0)
        self.sheet = declare(self, "contact_sheet", "", "write a PNG contact sheet of key frames here")
        self.publish_image = declare(self, "publish_image", True, "publish /render/image")
        self.report_file = declare(self, "report_file", "", "JSON report written at exit")
        self.renderer = None
        self.intact = None
        self.springs = None
        self.dirty = False
        self._drawn_intact = None
        self.frames_drawn = 0
        self.frames_seen = 0
        self.times = []
        self.keep = []                  # frames kept for the contact sheet (subsampled)
        self.writer = None
        self.counts = {"/render/image": 0}
        self.pending: dict[int, dict] = {}
        self.gate = FrameGate(self._on_states_complete, [BREAKS])
        self.pub = self.create_publisher(Image, "/render/image", qos_for("state", mode))
        self.create_subscription(ElementGeometry, "/edem/element_geometry", self._on_geometry, qos_for("latched"))
        self.create_subscription(SpringBreaks, BREAKS, lambda m: self.gate.event(BREAKS, m), qos_for("event"))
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
        from destruction_sim.render.camera import Camera
        from destruction_sim.render.renderer import Renderer
        g, springs, radii, _masses, _oids = cv.geometry_from_msg(msg)
        if self.renderer is None:
            lo = (g.centres - radii[:, None]).min(axis=0)
            hi = (g.centres + radii[:, None]).max(axis=0)
            eye, tgt = np.asarray(self.eye, float), np.asarray(self.target, float)
            aspect = self.width / self.height
            cam = (Camera(eye, tgt, fov_y_deg=self.fov) if np.any(eye != tgt) else
                   Camera.frame_bounds(lo, hi, aspect, self.azimuth, self.elevation, self.fov))
            self.renderer = Renderer(self.width, self.height, cam)
            self.get_logger().info(f"renderer: {self.renderer.gl_renderer}, {self.width}x{self.height}")
        old = self.intact
        self.springs = springs
        self.intact = np.ones(len(springs), bool)
        if old is not None:               # geometry re-sent after a spawn: springs are appended
            self.intact[:len(old)] = old[:len(springs)]
        self.renderer.set_geometry(g, springs, radii=radii)
        self.dirty = True
        waiting, self._waiting = self._waiting, []
        for m in waiting:
            self._on_states(m)

    def _on_states(self, msg: ElementStates) -> None:
        if self.renderer is None:
            self._waiting.append(msg)
            return
        self.gate.marker(int(msg.frame), msg, {BREAKS: int(msg.spring_breaks_in_frame)})

    def _on_states_complete(self, frame: int, msg: ElementStates, events: dict) -> None:
        if events[BREAKS]:
            # copy on write: frame k is drawn with k's springs even if k+1's breaks come
            # in while k still waits for its debris or dust
            self.intact = self.intact.copy()
            for b in events[BREAKS]:
                s = np.array(cv.get(b, "springs"), dtype=np.int64)
                self.intact[s[s < len(self.intact)]] = False
        self.pending.setdefault(frame, {}).update(states=msg, intact=self.intact)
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
        from destruction_sim.render.renderer import DebrisFrame, DustFrame
        st = parts["states"]
        self.frames_seen += 1
        if frame % self.every == 0:
            n = cv.check_count(st, {"positions": 3, "orientations": 4, "active": 1})
            debris = dust = None
            if "debris" in parts and parts["debris"].count:
                d = parts["debris"]
                debris = DebrisFrame(cv.get(d, "positions", (-1, 3)), cv.get(d, "orientations", (-1, 4)),
                                     cv.get(d, "sizes"), cv.get(d, "source_elements"))
            if "dust" in parts:
                g = parts["dust"]
                from destruction_sim.core.dust.sim import decode
                dims = tuple(int(x) for x in g.dims)
                dens = decode(int(g.encoding), float(g.scale), cv.get(g, "data"), dims)
                detail = None
                if len(g.detail):
                    nx, ny, nz = dims
                    c = np.frombuffer(bytes(g.detail), dtype="<f2").astype(np.float32).reshape(nz, ny, nx, 3)
                    detail = np.transpose(c, (3, 2, 1, 0))
                dust = DustFrame(dens, np.asarray(g.origin), float(g.cell_size), detail=detail)
            t0 = time.perf_counter()
            intact = parts["intact"]
            if len(intact) != len(self.springs):      # geometry re-sent (spawn) since this frame
                intact = self.intact
            changed = self.dirty or intact is not self._drawn_intact
            img = self.renderer.render(cv.get(st, "positions", (n, 3)), cv.get(st, "orientations", (n, 4)),
                                       active=cv.get(st, "active"), debris=debris, dust=dust,
                                       springs_intact=intact if changed else None)
            self.dirty = False
            self._drawn_intact = intact
            self.times.append(time.perf_counter() - t0)
            self.frames_drawn += 1
            if self.publish_image:
                self.pub.publish(image_msg(img, st.header.stamp))
                self.counts["/render/image"] += 1
            if self.video:
                if self.writer is None:
                    from destruction_sim.render.video import VideoWriter
                    self.writer = VideoWriter(self.video, fps=self.video_fps)
                self.writer.write(img)
            if self.sheet:
                self.keep.append(img[::2, ::2].copy())
                if len(self.keep) > 64:
                    self.keep = self.keep[::2]
        self.acker.ack(frame, st.header.stamp)

    def report(self) -> dict:
        t = np.asarray(self.times) if self.times else np.zeros(1)
        return {"frames_seen": self.frames_seen, "frames_drawn": self.frames_drawn,
                "render_ms_median": float(np.median(t) * 1e3), "width": self.width, "height": self.height,
                "video": self.video if self.writer is not None else "",
                "published": dict(self.counts)}

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.sheet and self.keep:
            from destruction_sim.render.video import contact_sheet, key_frame_indices, write_png
            idx = key_frame_indices(len(self.keep), 8)
            write_png(self.sheet, contact_sheet([self.keep[i] for i in idx], columns=4))
        write_report(self.report_file, self.report())
        if self.renderer is not None:
            self.renderer.release()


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
