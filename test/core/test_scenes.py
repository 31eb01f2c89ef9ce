"""Scene files: loading, validation, and the outcome of each paper scene (Figs. 6-8)."""

import copy
import os

import numba
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from destruction_sim.core import params, scene

NAMES = ["wall_ball", "fragile_wall_ball", "column_ball"]


def _cfg(name):
    return scene.load_scene_file(scene.scene_path(name))


def test_list_scenes_has_the_three_paper_scenes():
    ls = scene.list_scenes()
    for n in NAMES:
        assert n in ls and len(ls[n]) > 20 and "\n" not in ls[n]


@pytest.mark.parametrize("name", NAMES)
def test_flat_ros_parameters_give_the_same_scene(name):
    import yaml

    with open(scene.scene_path(name)) as f:
        nested = yaml.safe_load(f)["edem_node"]["ros__parameters"]
    a = _cfg(name)
    b = scene.scene_from_params(params.flatten(nested), name=name, base_dir=a.base_dir)
    assert a == b
    assert all(o.kind in ("edem", "rigid") for o in a.objects)


def _write(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return p


BASE = """
edem_node:
  ros__parameters:
    objects: [wall]
    wall: {shape: box, size: [0.3, 0.08, 0.3], center: [0, 0, 0.15], elements: 64, element_radius: 0.017}
"""


@pytest.mark.parametrize("edit,key,hint", [
    (("elements: 64", "elemnts: 64"), "wall.elemnts", "elements"),
    (("objects: [wall]", "objects: [wall]\n    gravty: [0, 0, -9.81]"), "gravty", "gravity"),
    (("element_radius: 0.017}", "element_radius: 0.017, material_overrides: {k_pp: 1.0}}"),
     "wall.material_overrides.k_pp", "k_p"),
    (("element_radius: 0.017}", "element_radius: 0.017, material: concrte}"), "wall.material", "concrete"),
    (("objects: [wall]", "objects: [wall]\n    dt: -1.0"), "dt", "> 0"),
    (("shape: box", "shape: boxx"), "wall.shape", "box"),
    (("size: [0.3, 0.08, 0.3]", "size: [0.3, 0.08]"), "wall.size", "3 numbers"),
    (("objects: [wall]", "objects: [wall, ball]"), "ball", "no parameters"),
    (("objects: [wall]", "objects: [wall]\n    floor: {hieght: 0.0}"), "floor.hieght", "height"),
])
def test_invalid_scene_errors_name_the_key(tmp_path, edit, key, hint):
    p = _write(tmp_path, BASE.replace(*edit))
    with pytest.raises(params.ConfigError) as e:
        scene.load_scene_file(p)
    assert e.value.key == key and str(e.value).startswith(key + ":") and hint in str(e.value), str(e.value)


def test_valid_minimal_scene_builds(tmp_path):
    sim = scene.build(scene.load_scene_file(_write(tmp_path, BASE)))
    assert sim.object_names == ["wall"] and sim.state.n_elements == 64
    assert sim.shapes[0].volume == pytest.approx(0.3 * 0.08 * 0.3)
    assert sim.element_mass.sum() == pytest.approx(2400 * 0.3 * 0.08 * 0.3)
    assert sim.element_r_dust.shape == (64,) and sim.element_gs_modulus.shape == (64,)


def _components(sim, n):
    s = sim.state
    p = s.pairs[s.intact.astype(bool)]
    p = p[(p < n).all(axis=1)]
    g = coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    lab = np.where(s.active[:n].astype(bool), lab, -1)
    big = np.bincount(lab[lab >= 0]).argmax()
    return lab, big


def _run(sim, seconds):
    evs = sim.run(seconds)
    nb = sum(len(e.spring_breaks) for e in evs)
    nf = sum(len(e.element_fractures) for e in evs)
    assert nb == sim.springs_broken and nf == sim.elements_fractured
    return evs


def test_wall_ball_ball_passes_hole_opens_rest_joined():
    sim = scene.load("wall_ball")
    sim.threads = ALL_THREADS
    n = sim.object_elements(0).stop
    ball = sim.object_elements(1).start
    evs = _run(sim, 0.2)
    s = sim.state
    assert s.pos[ball, 1] > 0.04 + 0.15 + 0.5        # the ball is through and past the wall
    assert s.vel[ball, 1] > 0.5 * 20.0               # and kept most of its speed
    ini = sim.initial_positions[:n]
    rho = np.hypot(ini[:, 0], ini[:, 2] - 0.5)       # distance from the impact axis
    lab, big = _components(sim, n)
    assert np.all(lab[rho < 0.12] != big)            # a hole around the impact
    assert np.all(lab[rho > 0.3] == big)             # the wall outside it stays joined
    assert np.mean(lab == big) > 0.75
    assert sim.elements_fractured > 0
    fr = np.concatenate([e.element_fractures.element for e in evs])
    assert np.all(rho[fr] < 0.3)                     # fractures only near the impact
    br = np.concatenate([e.spring_breaks.spring for e in evs])
    mid = 0.5 * (ini[sim.springs[br, 0]] + ini[sim.springs[br, 1]])
    assert np.mean(np.hypot(mid[:, 0], mid[:, 2] - 0.5) < 0.35) > 0.9


def test_fragile_ball_crumbles():
    sim = scene.load("fragile_wall_ball")
    sim.threads = ALL_THREADS
    bsl = sim.object_elements(1)
    _run(sim, 0.3)
    s = sim.state
    in_ball = s.pairs[:, 0] >= bsl.start
    assert in_ball.sum() > 500
    assert 1.0 - s.intact[in_ball].mean() > 0.5      # most of its springs are broken
    lab, big = _components(sim, bsl.stop)
    ball_lab = lab[bsl]
    assert np.bincount(ball_lab[ball_lab >= 0]).max() < 0.5 * (bsl.stop - bsl.start)  # no big lump left


def test_column_ball_breaks_at_the_impact():
    sim = scene.load("column_ball")
    sim.threads = ALL_THREADS
    n = sim.object_elements(0).stop
    ball = sim.object_elements(1).start
    evs = _run(sim, 0.3)
    s = sim.state
    assert s.vel[ball, 1] < 0.8 * 15.0                # the column took momentum
    assert sim.springs_broken > 300
    ini = sim.initial_positions[:n]
    br = np.concatenate([e.spring_breaks.spring for e in evs])
    zmid = 0.5 * (ini[sim.springs[br, 0], 2] + ini[sim.springs[br, 1], 2])
    assert np.mean(np.abs(zmid - 1.0) < 0.5) > 0.8    # breaks around the impact height (1.0 m)
    d = np.linalg.norm(s.pos[:n] - ini, axis=1)
    z = ini[:, 2]
    assert np.median(d[(z > 0.9) & (z < 1.1)]) > 0.1  # the struck part is knocked away
    assert np.median(d[z < 0.3]) < 0.5 * np.median(d[(z > 0.9) & (z < 1.1)])


def _standing_config(name):
    """The scene with its rigid impactors removed; an EDEM ball is put at rest on the floor
    away from the wall."""
    cfg = copy.deepcopy(_cfg(name))
    objs = []
    for o in cfg.objects:
        if o.kind == "rigid":
            continue
        o.velocity = (0.0, 0.0, 0.0)
        if o.shape == "sphere":
            o.center = (1.5, 0.0, cfg.floor.height + o.radius)
        objs.append(o)
    cfg.objects = objs
    cfg.threads = ALL_THREADS
    return cfg


# the suite runs one test at a time: these long physics runs use every core (the kernels give
# the same bits on any thread count, see test_edem_physics)
ALL_THREADS = numba.config.NUMBA_NUM_THREADS
DRIFT_TOL = 2.0e-3  # m: largest element displacement between t = 1 s and t = 5 s


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_objects_stand_on_the_floor_for_5_s(name):
    cfg = _standing_config(name)
    sim = scene.build(cfg)
    # set every object down on the floor (packing leaves its lowest element up to a few mm
    # above it; a drop is an impact, not standing)
    for oid in range(len(sim.objects)):
        sl = sim.object_elements(oid)
        gap = np.min(sim.state.pos[sl, 2] - sim.state.radius[sl]) - cfg.floor.height
        sim.state.pos[sl, 2] -= gap
        sim.initial_positions[sl, 2] -= gap
    sim.run(1.0)
    p1 = sim.state.pos.copy()
    sim.run(4.0)
    assert sim.sim_time == pytest.approx(5.0)
    assert sim.springs_broken == 0 and sim.elements_fractured == 0
    assert np.abs(sim.state.vel).max() < 0.05
    for oid, shape in sim.shapes.items():
        sl = sim.object_elements(oid)
        a, b = p1[sl], sim.state.pos[sl]
        if type(shape).__name__ == "Sphere":
            # a ball on a floor without rolling resistance may roll slowly: its shape must
            # not change (drift after removing the best rigid motion), its centre < 5 cm
            ca, cb = a.mean(axis=0), b.mean(axis=0)
            u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
            rot = (u @ vt).T
            drift = np.linalg.norm((a - ca) @ rot.T + cb - b, axis=1)
            assert np.linalg.norm(cb - ca) < 0.05
        else:
            drift = np.linalg.norm(b - a, axis=1)
        assert drift.max() < DRIFT_TOL, (sim.object_names[oid], drift.max())


def test_scene_files_hold_no_machine_paths():
    for n in NAMES:
        with open(scene.scene_path(n)) as f:
            t = f.read()
        checkout = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        for machine_path in (checkout, os.path.dirname(checkout), os.path.expanduser("~")):
            assert machine_path + os.sep not in t, machine_path
