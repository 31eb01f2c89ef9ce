"""The scene loader refuses non-finite and absurd magnitudes, naming the key (core/params.py
documents the bounds); values inside the bounds pass through unchanged."""
import copy
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from destruction_sim.core import params, scene
from destruction_sim.core.params import ConfigError, parse_scene_dict

BASE = {
    "objects": ["wall", "ball"],
    "polygons": ["side"],
    "side": {"vertices": [1.0, -1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 1.0]},
    "wall": {"shape": "box", "size": [0.3, 0.08, 0.3], "center": [0.0, 0.0, 0.15], "elements": 64,
             "element_radius": 0.017},
    "ball": {"shape": "sphere", "kind": "rigid", "radius": 0.1, "center": [0.0, -0.5, 0.2],
             "velocity": [0.0, 5.0, 0.0], "mass": 10.0, "angular_velocity": [0.0, 0.0, 0.0]},
}

# (path into BASE, the key the error must name, the documented bound: (lo, hi))
FIELDS = [
    (("wall", "center", 0), "wall.center[0]", (-params.MAX_COORD, params.MAX_COORD)),
    (("ball", "center", 2), "ball.center[2]", (-params.MAX_COORD, params.MAX_COORD)),
    (("ball", "velocity", 1), "ball.velocity[1]", (-params.MAX_SPEED, params.MAX_SPEED)),
    (("ball", "angular_velocity", 0), "ball.angular_velocity[0]",
     (-params.MAX_ANGULAR_SPEED, params.MAX_ANGULAR_SPEED)),
    (("wall", "size", 1), "wall.size[1]", (params.MIN_LENGTH, params.MAX_LENGTH)),
    (("ball", "radius"), "ball.radius", (params.MIN_LENGTH, params.MAX_LENGTH)),
    (("wall", "element_radius"), "wall.element_radius", (params.MIN_LENGTH, params.MAX_LENGTH)),
    (("ball", "mass"), "ball.mass", (params.MIN_MASS, params.MAX_MASS)),
    (("gravity", 2), "gravity[2]", (-params.MAX_GRAVITY, params.MAX_GRAVITY)),
    (("floor", "height"), "floor.height", (-params.MAX_COORD, params.MAX_COORD)),
    (("floor", "half_size"), "floor.half_size", (params.MIN_LENGTH, params.MAX_LENGTH)),
    (("side", "vertices", 4), "side.vertices[4]", (-params.MAX_COORD, params.MAX_COORD)),
]


def _with(path, value):
    d = copy.deepcopy(BASE)
    d.setdefault("gravity", [0.0, 0.0, -9.81])
    d.setdefault("floor", {"height": 0.0, "half_size": 5.0})
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return d


def _get(cfg, key):
    obj = {o.name: o for o in cfg.objects}
    name, _, rest = key.partition(".")
    if name == "gravity[2]":
        return cfg.gravity[2]
    if name == "floor":
        return getattr(cfg.floor, rest)
    if name == "side":
        return cfg.polygons[0].vertices[4]
    field, _, idx = rest.partition("[")
    v = getattr(obj[name], field)
    return v[int(idx[:-1])] if idx else v


def test_base_scene_is_valid():
    cfg = parse_scene_dict(_with(("seed",), 0))
    assert [o.name for o in cfg.objects] == ["wall", "ball"]


@pytest.mark.parametrize("path,key,bounds", FIELDS, ids=[f[1] for f in FIELDS])
@pytest.mark.parametrize("value,what", [(math.inf, "finite"), (-math.inf, "finite"), (math.nan, "finite"),
                                        (1.77e308, "must be"), (-1e30, "must be")])
def test_non_finite_and_absurd_values_are_refused_by_key(path, key, bounds, value, what):
    with pytest.raises(ConfigError) as e:
        parse_scene_dict(_with(path, value))
    assert e.value.key == key and what in str(e.value), str(e.value)


def test_bounds_themselves_are_accepted():
    for path, key, (lo, hi) in FIELDS:
        for v in (lo, hi):
            assert _get(parse_scene_dict(_with(path, v)), key) == pytest.approx(v, rel=1e-15), key


@pytest.mark.parametrize("edit,key", [
    ((("wall", "elements"), 10**9), "wall.elements"),
    ((("wall", "material_overrides"), {"density": 1e9}), "wall.material_overrides.density"),
    ((("wall", "material_overrides"), {"density": math.inf}), "wall.material_overrides.density"),
])
def test_counts_and_material_magnitudes(edit, key):
    with pytest.raises(ConfigError) as e:
        parse_scene_dict(_with(*edit))
    assert e.value.key == key


def test_a_yaml_file_with_inf_names_the_key(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("edem_node:\n  ros__parameters:\n    objects: [wall]\n"
                 "    wall: {shape: box, size: [0.3, 0.08, 0.3], center: [.inf, 0, 0.15], elements: 64,\n"
                 "           element_radius: 0.017, velocity: [1.0e300, 0, 0]}\n")
    with pytest.raises(ConfigError, match=r"^wall\.center\[0\]: must be finite"):
        scene.load_scene_file(p)


values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e5, 1e5),
                   st.sampled_from([0.0, -0.0, 1e-300, 1e-7, 1e308]))


@settings(max_examples=200, deadline=None)
@given(field=st.sampled_from(FIELDS), value=values)
def test_any_number_is_refused_by_key_or_kept_within_bounds(field, value):
    path, key, (lo, hi) = field
    try:
        cfg = parse_scene_dict(_with(path, value))
    except ConfigError as e:
        # refused: the error names the key, and the value really is outside what is allowed
        assert e.key == key, str(e)
        assert not (math.isfinite(value) and lo <= value <= hi), str(e)
        return
    got = _get(cfg, key)
    assert math.isfinite(got) and lo <= got <= hi and got == value
