"""Images out of the renderer: PNG read/write (zlib, no imaging library), a contact sheet of key
frames, and MP4 through an ffmpeg subprocess (Debian's ``ffmpeg`` on PATH, or the binary of the
``imageio-ffmpeg`` wheel if that is installed, or an explicit path).
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import zlib
from pathlib import Path
from typing import Optional, Sequence

import numpy as np


# ----------------------------------------------------------------------------- PNG

def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def encode_png(img: np.ndarray, level: int = 9) -> bytes:
    """(H, W, 3) or (H, W) uint8 -> PNG bytes (8-bit RGB / gray, 'up' filter)."""
    a = np.ascontiguousarray(img, dtype=np.uint8)
    if a.ndim == 2:
        a = a[..., None]
    h, w, c = a.shape
    if c not in (1, 3, 4):
        raise ValueError("need 1, 3 or 4 channels")
    color_type = {1: 0, 3: 2, 4: 6}[c]
    rows = a.reshape(h, w * c)
    up = rows.copy()
    up[1:] = rows[1:] - rows[:-1]         # filter 2 (Up), uint8 wraparound
    raw = np.concatenate([np.full((h, 1), 2, np.uint8), up], axis=1)
    raw[0, 0] = 0                          # first row: no filter (Up of row 0 == None anyway)
    raw[0, 1:] = rows[0]
    head = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", head) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), level))
            + _chunk(b"IEND", b""))


def write_png(path, img: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(img))
    return path


def decode_png(data: bytes) -> np.ndarray:
    """8-bit non-interlaced gray/RGB/RGBA PNG -> (H, W, C) uint8 (all five filter types)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, head = 8, [], None
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            head = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
        pos += 12 + n
    w, h, depth, ctype, _, _, interlace = head
    if depth != 8 or interlace or ctype not in (0, 2, 6):
        raise ValueError("only 8-bit non-interlaced gray/RGB/RGBA PNG")
    c = {0: 1, 2: 3, 6: 4}[ctype]
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(h, 1 + w * c)
    out = np.zeros((h, w * c), np.int32)
    prev = np.zeros(w * c, np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:  # Sub, Average, Paeth: sequential in x
            cur = np.zeros_like(line)
            for x in range(w * c):
                a = cur[x - c] if x >= c else 0
                b = prev[x]
                cc = prev[x - c] if x >= c else 0
                if f == 1:
                    pr = a
                elif f == 3:
                    pr = (a + b) // 2
                else:
                    p = a + b - cc
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - cc)
                    pr = a if (pa <= pb and pa <= pc) else (b if pb <= pc else cc)
                cur[x] = (line[x] + pr) & 255
        out[y] = cur
        prev = cur
    return out.astype(np.uint8).reshape(h, w, c)


def read_png(path) -> np.ndarray:
    return decode_png(Path(path).read_bytes())


# ----------------------------------------------------------------------------- contact sheet

def contact_sheet(frames: Sequence[np.ndarray], columns: int = 4, gap: int = 4,
                  background=(32, 32, 32), max_width: Optional[int] = None) -> np.ndarray:
    """Tile key frames (all (H, W, 3) uint8, same size) into one image, row-major."""
    if not frames:
        raise ValueError("no frames")
    fr = [np.asarray(f, dtype=np.uint8) for f in frames]
    h, w = fr[0].shape[:2]
    if any(f.shape != fr[0].shape for f in fr):
        raise ValueError("frames differ in size")
    if max_width is not None and columns * w > max_width:   # nearest-neighbour downscale
        s = max(1, int(np.ceil(columns * w / max_width)))
        fr = [f[::s, ::s] for f in fr]
        h, w = fr[0].shape[:2]
    cols = min(columns, len(fr))
    rows = -(-len(fr) // cols)
    sheet = np.empty((rows * h + (rows + 1) * gap, cols * w + (cols + 1) * gap, 3), np.uint8)
    sheet[:] = np.asarray(background, np.uint8)
    for i, f in enumerate(fr):
        r, c = divmod(i, cols)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y:y + h, x:x + w] = f
    return sheet


def key_frame_indices(n_frames: int, count: int = 8) -> np.ndarray:
    """Evenly spaced frame indices including the first and the last."""
    if n_frames <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.round(np.linspace(0, n_frames - 1, min(count, n_frames))).astype(np.int64))


# ----------------------------------------------------------------------------- MP4

def find_ffmpeg(explicit: Optional[str] = None) -> str:
    """ffmpeg executable: explicit path, $DSIM_FFMPEG, ``ffmpeg`` on PATH, imageio-ffmpeg's binary."""
    for cand in (explicit, os.environ.get("DSIM_FFMPEG")):
        if cand:
            return cand
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg  # deferred: optional wheel, only where no ffmpeg is installed
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as e:  # noqa: BLE001
        raise FileNotFoundError("no ffmpeg: install Debian ffmpeg or the imageio-ffmpeg wheel") from e


class VideoWriter:
    """Stream (H, W, 3) uint8 frames into an H.264 MP4 (yuv420p, even sizes padded).

    with VideoWriter("run.mp4", fps=60, metadata={"comment": "..."}) as vw:
        vw.write(img)

    ``metadata``: key -> text, written into the container (``ffmpeg -metadata``; MP4 keeps
    the standard keys such as ``comment`` and, with ``use_metadata_tags``, any other).
    """

    def __init__(self, path, fps: float = 30.0, crf: int = 20, preset: str = "veryfast",
                 ffmpeg: Optional[str] = None, codec: str = "libx264", metadata: Optional[dict] = None):
        self.path = Path(path)
        self.fps, self.crf, self.preset, self.codec = float(fps), int(crf), preset, codec
        if not self.fps > 0:
            raise ValueError(f"video fps must be > 0, got {fps}")
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.exe = find_ffmpeg(ffmpeg)
        self._proc = None
        self._size = None
        self.frames = 0

    def _start(self, w, h):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        cmd = [self.exe, "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", f"{self.fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", self.codec, "-pix_fmt", "yuv420p",
               "-crf", str(self.crf), "-preset", self.preset]
        for k, v in self.metadata.items():
            cmd += ["-metadata", f"{k}={v}"]
        cmd += ["-movflags", "+faststart+use_metadata_tags", str(self.path)]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        self._size = (h, w)

    def write(self, img: np.ndarray) -> None:
        a = np.ascontiguousarray(img, dtype=np.uint8)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError("frames must be (H, W, 3) uint8")
        if self._proc is None:
            self._start(a.shape[1], a.shape[0])
        elif a.shape[:2] != self._size:
            raise ValueError(f"frame size {a.shape[:2]} != first frame {self._size}")
        try:
            self._proc.stdin.write(a.tobytes())
        except BrokenPipeError:
            self.close()
            raise
        self.frames += 1

    def close(self) -> Path:
        if self._proc is not None:
            proc, self._proc = self._proc, None
            try:
                proc.stdin.close()
            except BrokenPipeError:
                pass
            err = proc.stderr.read().decode(errors="replace")
            rc = proc.wait()
            proc.stderr.close()
            if rc != 0:
                raise RuntimeError(f"ffmpeg failed ({rc}): {err.strip()}")
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
