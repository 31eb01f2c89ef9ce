"""Pinhole camera for the renderer: pose + vertical field of view, orbit helper and
a default framing from scene bounds.

Conventions: world frame ``world`` (z up, metres).  Matrices are numpy float64
row-major (``M @ p``); the renderer transposes them for GLSL's column-major mat4.
The view matrix maps world to camera (OpenGL: camera looks down -z, y up).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 world->camera matrix of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    n = np.linalg.norm(f)
    if n == 0:
        raise ValueError("camera eye and target coincide")
    f /= n
    u = np.asarray(up, dtype=np.float64)
    s = np.cross(f, u)
    if np.linalg.norm(s) < 1e-9:  # looking along up: pick another up
        s = np.cross(f, np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.9 else np.array([1.0, 0.0, 0.0]))
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (clip z in [-w, w])."""
    if not (0 < near < far):
        raise ValueError("need 0 < near < far")
    t = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = t / aspect
    m[1, 1] = t
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass
class Camera:
    """eye/target/up pose, vertical fov in degrees, clip planes in metres."""

    eye: np.ndarray = field(default_factory=lambda: np.array([0.5, -2.0, 0.8]))
    target: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.0, 0.5]))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    fov_y_deg: float = 40.0
    near: float = 0.05
    far: float = 50.0

    def __post_init__(self):
        self.eye = np.asarray(self.eye, dtype=np.float64).reshape(3)
        self.target = np.asarray(self.target, dtype=np.float64).reshape(3)
        self.up = np.asarray(self.up, dtype=np.float64).reshape(3)

    @classmethod
    def orbit(cls, target, distance, azimuth_deg=-90.0, elevation_deg=20.0, fov_y_deg=40.0,
              near=None, far=None, up=(0.0, 0.0, 1.0)) -> "Camera":
        """Camera on a sphere around ``target``; azimuth from +x towards +y, elevation above
        the xy plane.  azimuth -90 looks along +y."""
        a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
        d = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        target = np.asarray(target, dtype=np.float64)
        near = distance * 0.02 if near is None else near
        far = distance * 20.0 if far is None else far
        return cls(target + distance * d, target, np.asarray(up, float), fov_y_deg, near, far)

    @classmethod
    def frame_bounds(cls, lo, hi, aspect=16 / 9, azimuth_deg=-90.0, elevation_deg=20.0,
                     fov_y_deg=40.0, margin=1.15) -> "Camera":
        """Orbit camera that fits the box [lo, hi] (its bounding sphere, times margin)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = 0.5 * (lo + hi)
        rad = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6) * margin
        half = math.radians(fov_y_deg) / 2.0
        half_h = math.atan(math.tan(half) * min(aspect, 1.0))  # narrowest half angle
        dist = rad / math.sin(min(half, half_h))
        return cls.orbit(c, dist, azimuth_deg, elevation_deg, fov_y_deg,
                         near=max(dist - 4 * rad, dist * 0.01), far=dist + 40 * rad)

    def view_matrix(self) -> np.ndarray:
        return look_at(self.eye, self.target, self.up)

    def projection_matrix(self, aspect: float) -> np.ndarray:
        return perspective(self.fov_y_deg, aspect, self.near, self.far)

    def view_projection(self, aspect: float) -> np.ndarray:
        return self.projection_matrix(aspect) @ self.view_matrix()

    def project(self, points, width: int, height: int) -> np.ndarray:
        """(n,3) world points -> (n,2) pixel coordinates (x right, y down, pixel centres at +0.5)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        clip = np.c_[p, np.ones(len(p))] @ self.view_projection(width / height).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height]
