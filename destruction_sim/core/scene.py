"""Scenes: load a ROS 2 parameters file (or the flat parameters a node received), build
the EDEM simulation, list the built-in scenes of ``config/``.

    cfg = load_scene_file("config/wall_ball.yaml")        # -> params.SceneConfig
    cfg = scene_from_params({"objects": ["wall"], "wall.shape": "box", ...})
    sim = build(cfg)                                      # -> edem.sim.EdemSim
"""

from __future__ import annotations

import os

import numpy as np
import yaml

from . import cache, packing
from .edem import kernels as K
from .edem.sim import EdemSim
from .params import ConfigError, SceneConfig, make_material, parse_scene_dict, unflatten
from .shapes import Box, Cylinder, Sphere, TriangleMesh

CONFIG_DIR = os.path.normpath(os.path.join(os.path.dirname(__file__), "..", "..", "config"))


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
    """{scene name: one-line description} of the YAML scenes in ``config/``."""
    d = config_dir or CONFIG_DIR
    out = {}
    if not os.path.isdir(d):
        return out
    for fn in sorted(os.listdir(d)):
        if not fn.endswith((".yaml", ".yml")):
            continue
        try:
            cfg = load_scene_file(os.path.join(d, fn))
        except (ConfigError, OSError):
            continue
        out[cfg.name] = cfg.description.strip().splitlines()[0] if cfg.description.strip() else ""
    return out


def scene_path(name: str, config_dir: str | None = None) -> str:
    """Path of a built-in scene by name."""
    d = config_dir or CONFIG_DIR
    p = os.path.join(d, name + ".yaml")
    if not os.path.isfile(p):
        import difflib

        names = list(list_scenes(d))
        close = difflib.get_close_matches(name, names, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError("scene", f"unknown scene {name!r}{hint} (built-in: {', '.join(names)})")
    return p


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
    m = TriangleMesh.from_file(p)
    # mesh_file coordinates are taken relative to the object's center
    return TriangleMesh(m.vertices + np.asarray(c), m.triangles, name=p)


def _shape_state(shape) -> dict:
    """The public attributes of a shape (arrays, numbers, strings): what its geometry is made of."""
    return {k: v for k, v in vars(shape).items() if not k.startswith("_") and k != "name"
            and isinstance(v, (np.ndarray, int, float, str, bool, tuple, list))}


def build(cfg: SceneConfig) -> EdemSim:
    """Pack every EDEM object, create rigid impactors and the floor, check dt."""
    sim = EdemSim(dt=cfg.dt, frame_rate=cfg.frame_rate, gravity=cfg.gravity, linear_damping=cfg.linear_damping,
                  dt_policy=cfg.dt_policy, stability_safety=cfg.stability_safety, threads=cfg.threads)
    sim.scene = cfg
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
            shape = make_shape(o, cfg.base_dir)
            seed = o.seed if o.seed is not None else cfg.seed + idx
            kw = dict(max_iterations=pk.max_iterations, still_displacement=pk.still_displacement,
                      still_overlap=pk.still_overlap, max_spring_length=pk.max_spring_length,
                      segment_samples=pk.segment_samples)
            try:
                # deterministic for (shape, n, r, seed, packing parameters, code): cached on disk
                ck = cache.key(type(shape).__name__, _shape_state(shape), int(o.elements), float(o.element_radius),
                               int(seed), kw, cache.source_hash(packing, K.neighbours))
                pr = cache.get_or_compute("packing", ck, lambda: packing.fill(shape, o.elements, o.element_radius,
                                                                             seed, **kw))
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
