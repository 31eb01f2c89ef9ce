"""Parameters of the EDEM core as dataclasses, with units, and their validation.

A scene file is a ROS 2 parameters file keyed by node name::

    edem_node:
      ros__parameters:
        description: "..."
        dt: 1.0e-4                 # s
        objects: [wall, ball]
        wall: {shape: box, size: [1.0, 0.08, 1.0], center: [0, 0, 0.5], material: concrete,
               elements: 2048, element_radius: 0.017, material_overrides: {break_strain: 0.02}}
        ball: {shape: sphere, kind: rigid, radius: 0.15, center: [...], velocity: [...]}

ROS parameters cannot hold lists of dicts, so objects (and extra polygons) are listed by
name and each has its own namespace. ``parse_scene_dict`` takes the nested dict (YAML) and
``unflatten`` turns the flat dotted keys a ROS node receives into it. Errors are
``ConfigError`` (a ValueError) whose message starts with the dotted key; a misspelt key is
reported with the closest valid name.

Bounds: besides finite, a magnitude beyond what any scene of this simulator can mean is
refused, naming the key (the limits are far outside the useful range; they keep a typo such
as 1e38 from overflowing the state):

    positions (center, polygon vertices, floor height), m     |x| <= MAX_COORD = 1e4
    velocities, m/s                                            |v| <= MAX_SPEED = 1e3 per axis
    angular velocities, rad/s                                  |w| <= MAX_ANGULAR_SPEED = 1e4
    sizes, radii, heights, element radius, floor half size, m  MIN_LENGTH = 1e-6 .. MAX_LENGTH = 1e4
    masses, kg                                                 MIN_MASS = 1e-9 .. MAX_MASS = 1e9
    gravity, m/s^2                                             |g| <= MAX_GRAVITY = 1e3 per axis
    elements per object                                        2 .. MAX_ELEMENTS = 1e7
    material density, kg/m^3                                   0 < density <= MAX_DENSITY = 1e5
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any

from . import materials as _materials

MAX_COORD = 1.0e4          # m, |coordinate| of a position
MAX_SPEED = 1.0e3          # m/s, |velocity component|
MAX_ANGULAR_SPEED = 1.0e4  # rad/s, |angular velocity component|
MIN_LENGTH, MAX_LENGTH = 1.0e-6, 1.0e4   # m, sizes, radii, heights
MIN_MASS, MAX_MASS = 1.0e-9, 1.0e9       # kg
MAX_GRAVITY = 1.0e3        # m/s^2, |component|
MAX_ELEMENTS = 10_000_000  # EDEM elements of one object
MAX_DENSITY = 1.0e5        # kg/m^3 (osmium: 2.3e4)
_LENGTH = dict(lo=MIN_LENGTH, hi=MAX_LENGTH)


class ConfigError(ValueError):
    """Invalid scene or parameter value. ``key`` is the dotted parameter name."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}")


def _unknown(key_path: str, key: str, valid) -> ConfigError:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    hint = f"; did you mean '{close[0]}'?" if close else f" (valid: {', '.join(sorted(valid))})"
    return ConfigError(f"{key_path}{key}", f"unknown key{hint}")


# ---------------------------------------------------------------- value checkers
def _num(v, key, *, positive=False, nonneg=False, integer=False, lo=None, hi=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(key, f"expected a number, got {v!r}")
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise ConfigError(key, f"expected an integer, got {v!r}")
        v = int(v)
    else:
        v = float(v)
    if not math.isfinite(v):
        raise ConfigError(key, f"must be finite, got {v!r}")
    if positive and v <= 0:
        raise ConfigError(key, f"must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ConfigError(key, f"must be >= 0, got {v!r}")
    if lo is not None and v < lo:
        raise ConfigError(key, f"must be >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ConfigError(key, f"must be <= {hi}, got {v!r}")
    return v


def _vec(v, key, n=3, positive=False, bound=None, **limits):
    """``n`` numbers; ``bound``: each within [-bound, bound]; ``limits``: _num's lo / hi."""
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ConfigError(key, f"expected a list of {n} numbers, got {v!r}")
    if bound is not None:
        limits = dict(lo=-bound, hi=bound)
    return tuple(_num(x, f"{key}[{i}]", positive=positive, **limits) for i, x in enumerate(v))


def _choice(v, key, choices):
    if v not in choices:
        close = difflib.get_close_matches(str(v), choices, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(key, f"must be one of {list(choices)}, got {v!r}{hint}")
    return v


def _bool(v, key):
    if not isinstance(v, bool):
        raise ConfigError(key, f"expected true/false, got {v!r}")
    return v


def _str(v, key):
    if not isinstance(v, str):
        raise ConfigError(key, f"expected a string, got {v!r}")
    return v


# ---------------------------------------------------------------- dataclasses
@dataclass
class MaterialParams:
    """Material of an object. Units in the field comments."""

    name: str = "concrete"
    density: float = 2400.0       # kg/m^3; element mass = density * shape volume / elements
    k_cn: float = 1.0e5           # N/m, normal contact spring
    eta_cn: float = 10.0          # N s/m, normal contact dashpot
    eta_ct: float = 5.0           # N s/m, tangential contact dashpot
    k_p: float = 1.0e5            # N/m, pore spring
    eta_p: float = 10.0           # N s/m, pore spring dashpot (on the co-rotated stretch rate)
    break_strain: float = 0.03    # 1, spring breaks at |dx| > break_strain * rest length
    break_angle: float = 0.25     # rad, spring breaks at relative rotation > break_angle
    work_index: float = 12.0      # kWh per short ton, Bond work index W_i
    c_b_scale: float = 1.0        # 1, C_B = 39.7 * work_index * c_b_scale (scene effect)
    c_b: float | None = None      # J kg^-1 m^0.5; if set, used instead of 39.7 W_i c_b_scale
    gs_modulus: float = 0.7       # 1, Gaudin-Schuhmann distribution modulus m (0 < m <= 1)
    r_dust: float = 1.0e-6        # m, smallest debris size R_dust
    source: str = ""              # where the values come from

    @property
    def bond_c_b(self) -> float:
        """C_B of eq. (4) in J kg^-1 m^0.5, for W_I per unit mass (docs/paper_notes.md)."""
        if self.c_b is not None:
            return float(self.c_b)
        return _materials.BOND_SI_FACTOR * self.work_index * self.c_b_scale


_MAT_CHECK = {
    "density": dict(positive=True, hi=MAX_DENSITY), "k_cn": dict(nonneg=True), "eta_cn": dict(nonneg=True),
    "eta_ct": dict(nonneg=True), "k_p": dict(nonneg=True), "eta_p": dict(nonneg=True),
    "break_strain": dict(positive=True), "break_angle": dict(positive=True), "work_index": dict(positive=True),
    "c_b_scale": dict(positive=True), "c_b": dict(positive=True), "gs_modulus": dict(positive=True, hi=1.0),
    "r_dust": dict(positive=True),
}


def make_material(name: str, overrides: dict | None = None, key: str = "material") -> MaterialParams:
    """Preset ``name`` with ``overrides`` applied (each validated, typos reported)."""
    try:
        vals = _materials.preset(name)
    except KeyError as e:
        raise ConfigError(key, str(e.args[0])) from None
    overrides = dict(overrides or {})
    valid = set(_MAT_CHECK) | {"source"}
    okey = key.rsplit(".", 1)[0] + ".material_overrides." if "." in key else "material_overrides."
    for k, v in overrides.items():
        if k not in valid:
            raise _unknown(okey, k, valid)
        if k == "source":
            vals[k] = _str(v, okey + k)
        else:
            vals[k] = _num(v, okey + k, **_MAT_CHECK[k])
    return MaterialParams(name=name, **vals)


@dataclass
class PackingParams:
    """Fill and relaxation of Sect. 3.1.1."""

    max_iterations: int = 3000      # relaxation iterations at most
    still_displacement: float = 1e-2  # 1 (x element radius): still when max move per iteration is below
    still_overlap: float = 0.05     # 1 (x element radius): ... and max overlap is below (or no progress)
    max_spring_length: float = 1.6  # 1 (x element diameter): longer Delaunay edges get no spring
    segment_samples: int = 8        # points tested on each edge against a non-convex surface


@dataclass
class FloorParams:
    """The floor: one square polygon z = height, normal +z."""

    enabled: bool = True
    height: float = 0.0             # m
    half_size: float = 5.0          # m, half side of the square
    k_n: float = 1.0e6              # N/m, contact spring of the floor
    eta_n: float = 100.0            # N s/m, normal dashpot of the floor
    eta_t: float = 20.0             # N s/m, tangential dashpot of the floor


@dataclass
class PolygonParams:
    """A static convex planar polygon (wall). vertices counter-clockwise seen from the
    side the elements are on (flat list x0 y0 z0 x1 y1 z1 ..., m)."""

    name: str = ""
    vertices: tuple = ()
    k_n: float = 1.0e6              # N/m
    eta_n: float = 100.0            # N s/m
    eta_t: float = 20.0             # N s/m


@dataclass
class ObjectParams:
    """One object: an EDEM body (filled with bonded elements) or a rigid impactor."""

    name: str = ""
    shape: str = "box"              # box | sphere | cylinder | mesh
    kind: str = "edem"              # edem (bonded elements) | rigid (one large element)
    center: tuple = (0.0, 0.0, 0.0)  # m
    size: tuple | None = None       # m, box full size (x, y, z)
    radius: float | None = None     # m, sphere / cylinder radius
    height: float | None = None     # m, cylinder height (axis z)
    mesh_file: str | None = None    # STL/OBJ/PLY/OFF/glTF/GLB/3MF path (relative to the scene file's folder)
    scale: tuple = (1.0, 1.0, 1.0)  # 1, mesh: file units -> m, per axis (0.001 for a model in mm)
    fit_size: float | None = None   # m, mesh: then scaled uniformly so the largest bounding-box side is this
    repair: bool = False            # mesh: fix duplicate faces, winding, holes (reported) instead of refusing
    body: int | None = None         # mesh: which body of a multi-body file (0 = the largest)
    weld_tolerance: float = 1e-6    # 1 (x bounding-box diagonal), mesh: closer vertices are merged
    packing_fraction: float | None = None  # 1, edem: sphere volume / object volume (derives elements or radius)
    material: str = "concrete"      # preset name (materials.py)
    material_overrides: dict = field(default_factory=dict)
    elements: int = 0               # number of EDEM elements (edem)
    element_radius: float = 0.0     # m, EDEM element radius r (edem)
    velocity: tuple = (0.0, 0.0, 0.0)          # m/s, initial velocity
    angular_velocity: tuple = (0.0, 0.0, 0.0)  # rad/s, initial angular velocity (rigid)
    orientation: tuple = (0.0, 0.0, 0.0, 1.0)  # quaternion x y z w (rigid; mesh: rotates the model)
    mass: float | None = None       # kg (rigid); default density * volume
    kinematic: bool = False         # pose and velocity set from outside (rigid, or edem: moved rigidly, unbreakable)
    seed: int | None = None         # packing seed; default scene seed + object index


@dataclass
class SceneConfig:
    """A whole scene (``edem_node`` parameters)."""

    name: str = ""
    description: str = ""
    dt: float = 8.333333333e-5      # s, substep (1/12000)
    frame_rate: float = 60.0        # Hz, frames per simulated second
    duration: float = 3.0           # s, suggested run length
    gravity: tuple = (0.0, 0.0, -9.81)  # m/s^2
    linear_damping: float = 0.0     # 1/s, global drag on element velocity (0 = none)
    seed: int = 0
    dt_policy: str = "refuse"       # refuse | substep: what to do when dt exceeds the stability limit
    stability_safety: float = 0.6   # 1, fraction of the critical step allowed
    stability_check: str = "measured"   # measured | bound: the critical step measured on the network, or pair formulas
    threads: int = 0                # numba threads for the EDEM kernels (0 = chosen per frame, see EdemSim.threads)
    sleep: bool = True              # sleeping elements (core/edem/activity.py); False: integrate all (reference)
    floor: FloorParams = field(default_factory=FloorParams)
    packing: PackingParams = field(default_factory=PackingParams)
    polygons: list = field(default_factory=list)   # [PolygonParams]
    objects: list = field(default_factory=list)    # [ObjectParams]
    base_dir: str = "."             # folder relative paths are resolved against (not a parameter)


_SCENE_SCALARS = {
    "description": ("str", {}), "dt": ("num", dict(positive=True)), "frame_rate": ("num", dict(positive=True)),
    "duration": ("num", dict(positive=True)), "gravity": ("vec", dict(bound=MAX_GRAVITY)),
    "linear_damping": ("num", dict(nonneg=True)),
    "seed": ("num", dict(integer=True, nonneg=True)), "dt_policy": ("choice", ("refuse", "substep")),
    "stability_check": ("choice", ("measured", "bound")),
    "stability_safety": ("num", dict(positive=True, hi=1.0)), "threads": ("num", dict(integer=True, nonneg=True)),
    "sleep": ("bool", {}),
}
_PACK = {"max_iterations": dict(integer=True, positive=True), "still_displacement": dict(positive=True),
         "still_overlap": dict(positive=True), "max_spring_length": dict(positive=True),
         "segment_samples": dict(integer=True, nonneg=True)}
_FLOOR = {"enabled": None, "height": dict(lo=-MAX_COORD, hi=MAX_COORD), "half_size": dict(positive=True, **_LENGTH),
          "k_n": dict(nonneg=True), "eta_n": dict(nonneg=True), "eta_t": dict(nonneg=True)}
_OBJ_KEYS = {f.name for f in dataclasses.fields(ObjectParams)} - {"name"}


_MESH_ONLY = ("mesh_file", "scale", "fit_size", "repair", "body", "weld_tolerance")


def _parse_mesh_keys(o: ObjectParams, d: dict, key: str) -> None:
    """The keys of a shape: mesh object: file, units and placement, repair, body."""
    if "mesh_file" not in d:
        raise ConfigError(key + "mesh_file", "mesh needs 'mesh_file' (STL, OBJ, PLY, OFF, glTF/GLB or 3MF)")
    o.mesh_file = _str(d["mesh_file"], key + "mesh_file")
    if o.kind == "rigid":
        raise ConfigError(key + "kind", "rigid impactors must be a sphere or a box")
    sc = d.get("scale", 1.0)
    if isinstance(sc, (list, tuple)):
        o.scale = _vec(sc, key + "scale", positive=True)
    else:
        o.scale = (_num(sc, key + "scale", positive=True),) * 3
    if "fit_size" in d:
        o.fit_size = _num(d["fit_size"], key + "fit_size", positive=True)
    o.repair = _bool(d.get("repair", False), key + "repair")
    if "body" in d:
        o.body = _num(d["body"], key + "body", integer=True, nonneg=True)
    o.weld_tolerance = _num(d.get("weld_tolerance", 1e-6), key + "weld_tolerance", nonneg=True, hi=0.01)
    q = _vec(d.get("orientation", (0.0, 0.0, 0.0, 1.0)), key + "orientation", n=4)
    nq = math.sqrt(sum(x * x for x in q))
    if nq < 1e-9:
        raise ConfigError(key + "orientation", "quaternion must be non-zero")
    o.orientation = tuple(x / nq for x in q)


def _parse_object(name: str, d: Any, index: int) -> ObjectParams:
    key = name + "."
    if not isinstance(d, dict):
        raise ConfigError(name, f"object '{name}' is listed in 'objects' but has no parameters (a mapping)")
    for k in d:
        if k not in _OBJ_KEYS:
            raise _unknown(key, k, _OBJ_KEYS)
    o = ObjectParams(name=name)
    o.shape = _choice(d.get("shape", "box"), key + "shape", ("box", "sphere", "cylinder", "mesh"))
    o.kind = _choice(d.get("kind", "edem"), key + "kind", ("edem", "rigid"))
    o.center = _vec(d.get("center", (0.0, 0.0, 0.0)), key + "center", bound=MAX_COORD)
    if o.shape == "box":
        if "size" not in d:
            raise ConfigError(key + "size", "box needs 'size' [x, y, z] in m")
        o.size = _vec(d["size"], key + "size", positive=True, **_LENGTH)
    if o.shape in ("sphere", "cylinder"):
        if "radius" not in d:
            raise ConfigError(key + "radius", f"{o.shape} needs 'radius' in m")
        o.radius = _num(d["radius"], key + "radius", positive=True, **_LENGTH)
    if o.shape == "cylinder":
        if "height" not in d:
            raise ConfigError(key + "height", "cylinder needs 'height' in m")
        o.height = _num(d["height"], key + "height", positive=True, **_LENGTH)
    if o.shape == "mesh":
        _parse_mesh_keys(o, d, key)
    else:
        for k in _MESH_ONLY:
            if k in d:
                raise ConfigError(key + k, "only for shape: mesh")
    if o.kind == "rigid" and o.shape == "cylinder":
        raise ConfigError(key + "shape", "rigid impactors must be a sphere or a box")
    o.material = _str(d.get("material", "steel" if o.kind == "rigid" else "concrete"), key + "material")
    mo = d.get("material_overrides", {}) or {}
    if not isinstance(mo, dict):
        raise ConfigError(key + "material_overrides", "expected a mapping of material fields")
    make_material(o.material, mo, key=key + "material")  # validate now
    o.material_overrides = dict(mo)
    if o.kind == "edem":
        if "elements" not in d and "element_radius" not in d:
            raise ConfigError(key + "elements", "an edem object needs 'elements' or 'element_radius' (or both); "
                              "the other is derived from the volume and 'packing_fraction'")
        if "elements" in d:
            o.elements = _num(d["elements"], key + "elements", integer=True, lo=2, hi=MAX_ELEMENTS)
        if "element_radius" in d:
            o.element_radius = _num(d["element_radius"], key + "element_radius", positive=True, **_LENGTH)
        if "packing_fraction" in d:
            o.packing_fraction = _num(d["packing_fraction"], key + "packing_fraction", positive=True, hi=0.74)
        for k in ("mass", "angular_velocity") + (() if o.shape == "mesh" else ("orientation",)):
            if k in d:
                raise ConfigError(key + k, "only for kind: rigid")
        o.kinematic = _bool(d.get("kinematic", False), key + "kinematic")
    else:
        for k in ("elements", "element_radius", "packing_fraction"):
            if k in d:
                raise ConfigError(key + k, "only for kind: edem")
        if "mass" in d:
            o.mass = _num(d["mass"], key + "mass", positive=True, lo=MIN_MASS, hi=MAX_MASS)
        o.kinematic = _bool(d.get("kinematic", False), key + "kinematic")
        o.angular_velocity = _vec(d.get("angular_velocity", (0.0, 0.0, 0.0)), key + "angular_velocity",
                                  bound=MAX_ANGULAR_SPEED)
        q = _vec(d.get("orientation", (0.0, 0.0, 0.0, 1.0)), key + "orientation", n=4)
        nq = math.sqrt(sum(x * x for x in q))
        if nq < 1e-9:
            raise ConfigError(key + "orientation", "quaternion must be non-zero")
        o.orientation = tuple(x / nq for x in q)
    o.velocity = _vec(d.get("velocity", (0.0, 0.0, 0.0)), key + "velocity", bound=MAX_SPEED)
    if "seed" in d:
        o.seed = _num(d["seed"], key + "seed", integer=True, nonneg=True)
    return o


def parse_scene_dict(params: dict, name: str = "", base_dir: str = ".") -> SceneConfig:
    """Nested ``ros__parameters`` dict -> validated SceneConfig."""
    if not isinstance(params, dict):
        raise ConfigError("ros__parameters", "expected a mapping")
    cfg = SceneConfig(name=name, base_dir=base_dir)
    objs = params.get("objects")
    if objs is None:
        raise ConfigError("objects", "missing: list the object names, e.g. objects: [wall, ball]")
    if not isinstance(objs, (list, tuple)) or not objs or not all(isinstance(x, str) for x in objs):
        raise ConfigError("objects", f"expected a non-empty list of names, got {objs!r}")
    if len(set(objs)) != len(objs):
        raise ConfigError("objects", "duplicate object names")
    polys = params.get("polygons", []) or []
    if not isinstance(polys, (list, tuple)) or not all(isinstance(x, str) for x in polys):
        raise ConfigError("polygons", f"expected a list of names, got {polys!r}")
    reserved = set(_SCENE_SCALARS) | {"objects", "polygons", "floor", "packing", "use_sim_time"}
    for nm in list(objs) + list(polys):
        if nm in reserved:
            raise ConfigError(nm, "object/polygon name clashes with a scene parameter")
    valid = reserved | set(objs) | set(polys)
    for k in params:
        if k not in valid:
            raise _unknown("", k, valid)
    for k, (kind, opt) in _SCENE_SCALARS.items():
        if k not in params:
            continue
        v = params[k]
        if kind == "num":
            v = _num(v, k, **opt)
        elif kind == "vec":
            v = _vec(v, k, **opt)
        elif kind == "str":
            v = _str(v, k)
        elif kind == "choice":
            v = _choice(v, k, opt)
        elif kind == "bool":
            v = _bool(v, k)
        setattr(cfg, k, v)
    fl = params.get("floor", {}) or {}
    if not isinstance(fl, dict):
        raise ConfigError("floor", "expected a mapping")
    for k, v in fl.items():
        if k not in _FLOOR:
            raise _unknown("floor.", k, _FLOOR)
        setattr(cfg.floor, k, _bool(v, "floor." + k) if k == "enabled" else _num(v, "floor." + k, **_FLOOR[k]))
    pk = params.get("packing", {}) or {}
    if not isinstance(pk, dict):
        raise ConfigError("packing", "expected a mapping")
    for k, v in pk.items():
        if k not in _PACK:
            raise _unknown("packing.", k, _PACK)
        setattr(cfg.packing, k, _num(v, "packing." + k, **_PACK[k]))
    for pn in polys:
        d = params.get(pn)
        if not isinstance(d, dict) or "vertices" not in d:
            raise ConfigError(pn, "polygon needs 'vertices': flat list x0 y0 z0 x1 y1 z1 ...")
        pkeys = ("vertices", "k_n", "eta_n", "eta_t")
        for k in d:
            if k not in pkeys:
                raise _unknown(pn + ".", k, pkeys)
        vs = d["vertices"]
        if not isinstance(vs, (list, tuple)) or len(vs) < 9 or len(vs) % 3:
            raise ConfigError(pn + ".vertices", "need at least 3 vertices as a flat list of 3k numbers")
        pg = PolygonParams(pn, tuple(_num(x, f"{pn}.vertices[{i}]", lo=-MAX_COORD, hi=MAX_COORD)
                                     for i, x in enumerate(vs)))
        for k in pkeys[1:]:
            if k in d:
                setattr(pg, k, _num(d[k], f"{pn}.{k}", nonneg=True))
        cfg.polygons.append(pg)
    for i, on in enumerate(objs):
        cfg.objects.append(_parse_object(on, params.get(on), i))
    return cfg


def unflatten(flat: dict) -> dict:
    """{"wall.shape": "box", "objects": [...]} -> {"wall": {"shape": "box"}, "objects": [...]}."""
    out: dict = {}
    for k, v in flat.items():
        parts = str(k).split(".")
        d = out
        for p in parts[:-1]:
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(k, f"'{p}' is both a value and a namespace")
            d = nxt
        if parts[-1] in d and isinstance(d[parts[-1]], dict):
            raise ConfigError(k, f"'{parts[-1]}' is both a value and a namespace")
        d[parts[-1]] = v
    return out


def flatten(nested: dict, prefix: str = "") -> dict:
    """Inverse of ``unflatten`` (what a ROS node sees)."""
    out = {}
    for k, v in nested.items():
        kk = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, kk + "."))
        else:
            out[kk] = v
    return out
