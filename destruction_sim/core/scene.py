"""Scenes: load a ROS 2 parameters file (or the flat parameters a node received), build
the EDEM simulation, list the built-in scenes of ``config/``.

    cfg = load_scene_file("config/wall_ball.yaml")        # -> params.SceneConfig
    cfg = scene_from_params({"objects": ["wall"], "wall.shape": "box", ...})
    sim = build(cfg)                                      # -> edem.sim.EdemSim
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import yaml

from . import cache, meshbvh, packing
from .edem import kernels as K
from .edem.sim import EdemSim
from .params import ConfigError, SceneConfig, make_material, parse_scene_dict, unflatten
from .scene_files import config_dirs, resolve_scene, scene_path  # noqa: F401  (part of this module's API)
from .shapes import Box, Cylinder, Sphere, TriangleMesh


def load_scene_file(path, node_name: str = "edem_node", ignore=()) -> SceneConfig:
    """Parse and validate a scene YAML (``<node_name>: ros__parameters: {...}``). Keys in
    ``ignore`` are the node's own parameters (mode, lockstep_window, ...), not the scene's."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(path, "no such scene file")
    with open(path) as f:
        try:
            doc = yaml.safe_load(f)
        except yaml.YAMLError as e:
            raise ConfigError(path, f"invalid YAML: {e}") from None
    if not isinstance(doc, dict) or node_name not in doc:
        have = list(doc) if isinstance(doc, dict) else []
        raise ConfigError(node_name, f"{path}: no '{node_name}' section (found {have})")
    sec = doc[node_name]
    if not isinstance(sec, dict) or "ros__parameters" not in sec:
        raise ConfigError(f"{node_name}.ros__parameters", f"{path}: missing")
    name = os.path.splitext(os.path.basename(path))[0]
    params = {k: v for k, v in (sec["ros__parameters"] or {}).items() if k not in set(ignore)}
    return parse_scene_dict(params, name=name, base_dir=os.path.dirname(os.path.abspath(path)))


def scene_from_params(flat: dict, name: str = "", base_dir: str = ".") -> SceneConfig:
    """SceneConfig from flattened parameters with dotted keys (what a ROS node receives)."""
    return parse_scene_dict(unflatten(dict(flat)), name=name, base_dir=base_dir)


def list_scenes(config_dir: str | None = None) -> dict:
    """{scene name: one-line description} of the built-in YAML scenes (``config_dirs``; the
    first folder that has a name wins)."""
    out = {}
    for d in ([config_dir] if config_dir else config_dirs()):
        if not os.path.isdir(d):
            continue
        for fn in sorted(os.listdir(d)):
            if not fn.endswith((".yaml", ".yml")):
                continue
            try:
                cfg = load_scene_file(os.path.join(d, fn))
            except (ConfigError, OSError):
                continue
            if cfg.name not in out:
                out[cfg.name] = cfg.description.strip().splitlines()[0] if cfg.description.strip() else ""
    return out


def make_shape(o, base_dir: str = "."):
    """The closed surface of an ObjectParams."""
    c = o.center
    if o.shape == "box":
        return Box(c, [s / 2.0 for s in o.size])
    if o.shape == "sphere":
        return Sphere(c, o.radius)
    if o.shape == "cylinder":
        return Cylinder(c, o.radius, o.height / 2.0)
    p = o.mesh_file if os.path.isabs(o.mesh_file) else os.path.join(base_dir, o.mesh_file)
    m = TriangleMesh.from_file(p, weld_tolerance=o.weld_tolerance, repair=o.repair, body=o.body)
    v = place_mesh(m.vertices, o.scale, o.orientation, o.fit_size, c)
    placed = TriangleMesh(v, m.triangles, name=p)
    placed.changes = m.changes
    if m.changes:

        warnings.warn(f"{o.name}: {p}: {'; '.join(m.changes)}", stacklevel=2)
    return placed


def place_mesh(v, scale=(1.0, 1.0, 1.0), orientation=(0.0, 0.0, 0.0, 1.0), fit_size=None, center=(0.0, 0.0, 0.0)):
    """File coordinates -> metres: scaled per axis, rotated by the quaternion (x y z w) about
    the file's origin, scaled uniformly so the largest bounding-box side is ``fit_size`` (m)
    if given, and the file's origin moved to ``center``."""
    x, y, z, w = orientation
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    v = (np.asarray(v, dtype=np.float64) * np.asarray(scale, dtype=np.float64)) @ rot.T
    if fit_size is not None:
        v = v * (float(fit_size) / float(np.ptp(v, axis=0).max()))
    return v + np.asarray(center, dtype=np.float64)


def _shape_state(shape) -> dict:
    """The public attributes of a shape (arrays, numbers, strings): what its geometry is made of."""
    return {k: v for k, v in vars(shape).items() if not k.startswith("_") and k != "name"
            and isinstance(v, (np.ndarray, int, float, str, bool, tuple, list))}


def build(cfg: SceneConfig) -> EdemSim:
    """Pack every EDEM object, create rigid impactors and the floor, check dt."""
    sim = EdemSim(dt=cfg.dt, frame_rate=cfg.frame_rate, gravity=cfg.gravity, linear_damping=cfg.linear_damping,
                  dt_policy=cfg.dt_policy, stability_safety=cfg.stability_safety, threads=cfg.threads,
                  stability_check=cfg.stability_check)
    sim.scene = cfg
    sim.sleep = bool(cfg.sleep)
    if cfg.floor.enabled:
        f = cfg.floor
        sim.add_floor(f.height, f.half_size, f.k_n, f.eta_n, f.eta_t)
    for pg in cfg.polygons:
        try:
            sim.add_polygon(list(pg.vertices), pg.k_n, pg.eta_n, pg.eta_t)
        except ValueError as e:
            raise ConfigError(f"{pg.name}.vertices", str(e)) from None
    pk = cfg.packing
    for idx, o in enumerate(cfg.objects):
        mat = make_material(o.material, o.material_overrides, key=f"{o.name}.material")
        if o.kind == "edem":
            try:
                shape = make_shape(o, cfg.base_dir)
                n_el, r_el = packing.element_size(shape, o.elements, o.element_radius, o.packing_fraction,
                                                      check_fill=not o.kinematic)
            except ValueError as e:
                raise ConfigError(o.name, str(e)) from None
            seed = o.seed if o.seed is not None else cfg.seed + idx
            kw = dict(max_iterations=pk.max_iterations, still_displacement=pk.still_displacement,
                      still_overlap=pk.still_overlap, max_spring_length=pk.max_spring_length,
                      segment_samples=pk.segment_samples)
            try:
                # deterministic for (shape, n, r, seed, packing parameters, code): cached on disk
                ck = cache.key(type(shape).__name__, _shape_state(shape), n_el, r_el,
                               int(seed), kw, cache.source_hash(packing, K.neighbours, meshbvh))
                pr = cache.get_or_compute("packing", ck, lambda: packing.fill(shape, n_el, r_el, seed, **kw))
                if not o.kinematic:      # a kinematic object is moved rigidly: its springs never act
                    packing.check_solid(pr, o.name)
            except ValueError as e:
                raise ConfigError(o.name, str(e)) from None
            sim.add_edem_object(o.name, shape, pr, mat, velocity=o.velocity, kinematic=o.kinematic)
        elif o.shape == "sphere":
            sim.spawn_rigid_sphere(o.center, o.radius, mass=o.mass, velocity=o.velocity,
                                   angular_velocity=o.angular_velocity, material=mat, name=o.name,
                                   kinematic=o.kinematic)
        else:
            sim.spawn_rigid_box(o.center, [s / 2.0 for s in o.size], orientation=o.orientation, mass=o.mass,
                                velocity=o.velocity, angular_velocity=o.angular_velocity, material=mat,
                                name=o.name, kinematic=o.kinematic)
    sim.freeze_initial()
    sim._check_dt()
    return sim


def load(name_or_path: str, node_name: str = "edem_node") -> EdemSim:
    """Build a built-in scene by name, or a scene file by path."""
    p = name_or_path if os.path.isfile(name_or_path) else scene_path(name_or_path)
    return build(load_scene_file(p, node_name))
