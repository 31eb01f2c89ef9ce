"""User models: file formats, welding, defects (refusal or repair), bodies, units and
placement, element sizing, and the BVH queries against the brute-force reference."""

import struct

import manifold3d as m3
import numpy as np
import pytest

from destruction_sim.core import meshio, packing, scene
from destruction_sim.core.meshbvh import MeshBVH
from destruction_sim.core.params import ConfigError, parse_scene_dict
from destruction_sim.core.shapes import Box, MeshError, Sphere, TriangleMesh, _mesh_query


def _np(man):
    m = man.to_mesh64()
    return np.asarray(m.vert_properties)[:, :3].copy(), np.asarray(m.tri_verts).astype(np.int64)


def _volume(v, t):
    return float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6)


def _cube(size=1.0):
    return Box([0, 0, 0], [size / 2] * 3).triangle_mesh()


def _l_union():
    """Non-convex: two overlapping cubes (volume 2 - 1/8)."""
    return _np(m3.Manifold.cube([1, 1, 1]) + m3.Manifold.cube([1, 1, 1]).translate([0.5, 0.5, 0.5]))


def _write_obj(path, v, t):
    with open(path, "w") as f:
        f.writelines(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in v)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t)
    return path


def _write_stl_binary(path, tri):
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(tri)))
        for a in tri:
            f.write(struct.pack("<12fH", 0, 0, 0, *np.asarray(a, float).ravel().tolist(), 0))
    return path


# ------------------------------------------------------------------ formats and welding

@pytest.mark.parametrize("fmt", ["stl", "stl_ascii", "obj", "ply", "off", "glb", "gltf", "3mf"])
def test_every_format_loads_the_same_closed_mesh(tmp_path, fmt):
    import trimesh

    v, t = Sphere([0.1, 0.2, 0.3], 0.5).triangle_mesh(2)
    ext = {"stl_ascii": "stl"}.get(fmt, fmt)
    p = tmp_path / f"ball_{fmt}.{ext}"
    data = trimesh.Trimesh(v, t, process=False).export(file_type=fmt)
    if isinstance(data, dict):          # gltf: the json and its buffer files
        for name, blob in data.items():
            (tmp_path / name).write_bytes(blob)
        p = tmp_path / "model.gltf"
    else:
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    m = TriangleMesh.from_file(p)
    assert len(m.triangles) == len(t) and len(m.vertices) == len(v)
    assert m.volume == pytest.approx(_volume(v, t), rel=1e-6)


def test_stl_float_noise_is_welded_relative_to_size(tmp_path):
    v, t = Sphere([0, 0, 0], 30.0).triangle_mesh(3)        # 1280 triangles, "mm"
    rng = np.random.default_rng(0)
    soup = v[t] + rng.uniform(-3e-7, 3e-7, (len(t), 3, 3)) * 60  # every corner its own noisy copy
    p = _write_stl_binary(tmp_path / "noisy.stl", soup)
    m = TriangleMesh.from_file(p)
    assert len(m.vertices) == len(v) and len(m.triangles) == len(t)
    assert m.volume == pytest.approx(_volume(v, t), rel=1e-4)
    with pytest.raises(MeshError) as e:                    # no welding: float-noise gaps everywhere
        TriangleMesh.from_file(p, weld_tolerance=0.0)
    assert str(e.value).startswith(f"{p}: not closed: boundary edges used by one triangle only: {3 * len(t)} ")


def test_unsupported_and_unreadable_files(tmp_path):
    p = tmp_path / "model.step"
    p.write_text("ISO-10303-21;")
    with pytest.raises(MeshError, match=r"model.step: unsupported mesh format '.step' \(use .stl, .obj"):
        TriangleMesh.from_file(p)
    q = tmp_path / "empty.obj"
    q.write_text("# nothing\n")
    with pytest.raises(MeshError, match="empty.obj: empty mesh"):
        TriangleMesh.from_file(q)
    with pytest.raises(MeshError, match="missing.stl: no such file"):
        TriangleMesh.from_file(tmp_path / "missing.stl")


# ------------------------------------------------------------------ defects

def _defect_cases():
    v, t = _cube()
    return {
        "open": (v, t[:-2], "not closed: boundary edges used by one triangle only: 4"),
        "fin": (np.vstack([v, [[0.0, 0.0, 2.0]]]), np.vstack([t, [[0, 1, 8]]]),
                "non-manifold: edges shared by more than two triangles: 1"),
        "edge_shared": (np.vstack([v, v + [1.0, 1.0, 0.0]]), np.vstack([t, t + 8]),
                        "non-manifold: edges shared by more than two triangles: 1"),
        "flipped": (v, np.vstack([t[:-1], t[-1:, ::-1]]),
                    "inconsistently oriented: directed edges used twice (flipped faces): 3"),
        "duplicate": (v, np.vstack([t, t[:1]]), "duplicate faces: 1"),
        "inverted": (v, t[:, ::-1], "inverted: inward-facing normals, signed volume <= 0: 1"),
        "selfcross": (np.vstack([v, v + [0.3, 0.4, 0.2]]), np.vstack([t, t + 8]),
                      "self-intersecting: crossing triangle pairs: "),
    }


@pytest.mark.parametrize("case", list(_defect_cases()))
def test_defects_refused_in_one_line_naming_file_defect_and_count(tmp_path, case):
    v, t, msg = _defect_cases()[case]
    p = _write_obj(tmp_path / f"{case}.obj", v, t)
    with pytest.raises(MeshError) as e:
        TriangleMesh.from_file(p)
    text = str(e.value)
    assert text.startswith(f"{p}: {msg}") and "\n" not in text, text
    if case == "selfcross":
        assert int(text.split(": ")[-1]) > 0 and "repair" not in text


def test_repair_fixes_holes_winding_duplicates_inversion_and_reports(tmp_path):
    v, t = _cube()
    cases = {
        "open": (t[:-1], "filled holes: 1 face(s) added, 3 of 3 open edge(s) closed"),
        "flipped": (np.vstack([t[:-1], t[-1:, ::-1]]), "re-wound 1 face(s)"),
        "duplicate": (np.vstack([t, t[:2]]), "removed 2 duplicate face(s)"),
        "inverted": (t[:, ::-1], "flipped all 12 faces (the mesh was inside out)"),
    }
    for name, (tt, change) in cases.items():
        p = _write_obj(tmp_path / f"{name}.obj", v, tt)
        with pytest.raises(MeshError, match="repair: true can fix this"):
            TriangleMesh.from_file(p)
        m = TriangleMesh.from_file(p, repair=True)
        assert m.volume == pytest.approx(1.0) and len(m.triangles) == 12, name
        assert any(c.startswith(change) for c in m.changes), (name, m.changes)


def test_a_scene_reports_the_repair(tmp_path):
    v, t = Box([0, 0, 0.5], [0.5, 0.5, 0.5]).triangle_mesh()
    _write_obj(tmp_path / "part.obj", v, t[:-1])
    cfg = parse_scene_dict(_scene({"repair": True}), base_dir=str(tmp_path))
    with pytest.warns(UserWarning, match=r"part: .*part.obj: filled holes: 1 face\(s\) added"):
        s = scene.make_shape(cfg.objects[0], str(tmp_path))
    assert s.volume == pytest.approx(1.0)
    cfg = parse_scene_dict(_scene({}), base_dir=str(tmp_path))
    with pytest.raises(MeshError, match="part.obj: not closed: boundary edges used by one triangle only: 3"):
        scene.make_shape(cfg.objects[0], str(tmp_path))


def test_repair_refuses_what_it_cannot_fix(tmp_path):
    v, t, _ = _defect_cases()["selfcross"]
    p = _write_obj(tmp_path / "selfcross.obj", v, t)
    with pytest.raises(MeshError, match="self-intersecting"):
        TriangleMesh.from_file(p, repair=True)


def test_self_intersections_bvh_equals_brute_force():
    from destruction_sim.core.meshbvh import _tris_cross

    v, t = _cube()
    v2, t2 = Sphere([0.4, 0.3, 0.2], 0.45).triangle_mesh(2)
    v, t = np.vstack([v, v2]), np.vstack([t, t2 + len(v)])
    brute = 0
    for i in range(len(t)):
        for j in range(i + 1, len(t)):
            if not set(t[i]) & set(t[j]) and _tris_cross(v, t, i, j, 1e-9):
                brute += 1
    assert brute > 0
    assert MeshBVH(v, t).self_intersections() == brute
    assert MeshBVH(*Sphere([0, 0, 0], 1).triangle_mesh(3)).self_intersections() == 0


# ------------------------------------------------------------------ bodies

def test_several_bodies_refused_with_count_or_picked(tmp_path):
    v, t = _cube(1.0)
    v2, t2 = _cube(0.5)
    p = _write_obj(tmp_path / "two.obj", np.vstack([v, v2 + 3.0]), np.vstack([t, t2 + 8]))
    with pytest.raises(MeshError) as e:
        TriangleMesh.from_file(p)
    assert str(e.value).startswith(f"{p}: 2 separate bodies (volumes 1, 0.125 in file units^3)")
    assert TriangleMesh.from_file(p, body=0).volume == pytest.approx(1.0)
    assert TriangleMesh.from_file(p, body=1).volume == pytest.approx(0.125)
    with pytest.raises(MeshError, match="body 2 does not exist: the file has 2 bodies"):
        TriangleMesh.from_file(p, body=2)


def test_a_cavity_belongs_to_its_body(tmp_path):
    vo, to = Sphere([0, 0, 0], 1.0).triangle_mesh(2)
    vi, ti = Sphere([0, 0, 0], 0.5).triangle_mesh(2)
    p = _write_obj(tmp_path / "hollow.obj", np.vstack([vo, vi]), np.vstack([to, ti[:, ::-1] + len(vo)]))
    m = TriangleMesh.from_file(p)
    assert m.volume == pytest.approx(_volume(vo, to) - _volume(vi, ti))
    assert not m.contains([[0, 0, 0]])[0] and m.contains([[0.75, 0, 0]])[0]


# ------------------------------------------------------------------ units and placement

def _scene(obj, **extra):
    d = {"objects": ["part"], "part": {"shape": "mesh", "mesh_file": "part.obj", "elements": 200, **obj}}
    d.update(extra)
    return d


def test_millimetre_model_scaled_oriented_and_fitted(tmp_path):
    v, t = Box([10.0, 5.0, 2.5], [10.0, 5.0, 2.5]).triangle_mesh()   # 20 x 10 x 5 mm, corner at origin
    _write_obj(tmp_path / "part.obj", v, t)

    def shape(**kw):
        cfg = parse_scene_dict(_scene(kw), base_dir=str(tmp_path))
        return scene.make_shape(cfg.objects[0], str(tmp_path))

    s = shape(scale=0.001, center=[1.0, 0, 0])
    lo, hi = s.bounds()
    assert np.allclose(lo, [1.0, 0, 0]) and np.allclose(hi, [1.02, 0.01, 0.005])
    assert s.volume == pytest.approx(1e-6)
    s = shape(scale=[0.001, 0.002, 0.001])
    assert np.allclose(np.ptp(s.vertices, axis=0), [0.02, 0.02, 0.005])
    h = np.sqrt(0.5)
    s = shape(scale=0.001, orientation=[0, 0, h, h])                    # +90 deg about z
    assert np.allclose(s.bounds()[0], [-0.01, 0, 0]) and np.allclose(s.bounds()[1], [0, 0.02, 0.005])
    s = shape(fit_size=0.6)
    assert np.allclose(np.ptp(s.vertices, axis=0), [0.6, 0.3, 0.15])
    assert s.volume > 0


@pytest.mark.parametrize("obj, msg", [
    ({"scael": 0.001}, "part.scael: unknown key; did you mean 'scale'?"),
    ({"fit_sise": 1.0}, "part.fit_sise: unknown key; did you mean 'fit_size'?"),
    ({"scale": -1.0}, "part.scale: must be > 0, got -1.0"),
    ({"scale": [1, 1]}, "part.scale: expected a list of 3 numbers"),
    ({"fit_size": 0}, "part.fit_size: must be > 0"),
    ({"orientation": [0, 0, 0, 0]}, "part.orientation: quaternion must be non-zero"),
    ({"repair": "yes"}, "part.repair: expected true/false"),
    ({"body": -1}, "part.body: must be >= 0"),
    ({"packing_fraction": 0.9}, "part.packing_fraction: must be <= 0.74"),
])
def test_mesh_keys_checked(obj, msg):
    with pytest.raises(ConfigError) as e:
        parse_scene_dict(_scene(obj))
    assert str(e.value).startswith(msg), str(e.value)


def test_mesh_keys_refused_on_other_shapes():
    d = {"objects": ["b"], "b": {"shape": "box", "size": [1, 1, 1], "elements": 100, "scale": 2.0}}
    with pytest.raises(ConfigError, match="b.scale: only for shape: mesh"):
        parse_scene_dict(d)


# ------------------------------------------------------------------ element size

def test_element_size_derived_either_way_and_checked():
    b = Box([0, 0, 0], [0.5, 0.04, 0.5])                       # the paper's wall, 0.08 m^3
    n, r = packing.element_size(b, 2048, 0, 0.527)
    assert n == 2048 and r == pytest.approx(0.017, rel=2e-3)
    n, r = packing.element_size(b, 0, 0.017, None)
    assert r == 0.017 and n * 4 / 3 * np.pi * 0.017 ** 3 / 0.08 == pytest.approx(packing.DEFAULT_FRACTION, rel=1e-3)
    assert packing.element_size(b, 2048, 0.017) == (2048, 0.017)


def test_impossible_fill_refused_at_once_with_the_achievable_count():
    c = Box([0, 0, 0.75], [0.05, 0.05, 0.75])                  # a tall square column, 0.015 m^3
    with pytest.raises(ValueError) as e:
        packing.element_size(c, 600, 0.017)
    # the volume deeper than r/2: the column shrunk by r/2 on every side
    deep = (0.1 - 0.017) ** 2 * (1.5 - 0.017)
    cap = packing.max_elements(c, 0.017)
    assert cap == pytest.approx(packing.MAX_DEEP_FRACTION * deep / (4 / 3 * np.pi * 0.017 ** 3), rel=0.02)
    assert str(e.value).startswith(f"impossible fill: 600 elements of radius 0.017 m (fraction 82% of the volume "
                                   f"0.015 m^3) cannot be relaxed inside the shape: at most {cap} elements")
    # a thin wall holds fewer per volume than a thick block
    wall, block = Box([0, 0, 0], [0.5, 0.015, 0.5]), Box([0, 0, 0], [0.1, 0.1, 0.1])
    assert packing.max_elements(wall, 0.017) / wall.volume < 0.7 * packing.max_elements(block, 0.017) / block.volume
    # the paper's wall and column scenes are within reach
    assert packing.element_size(Box([0, 0, 0], [0.5, 0.04, 0.5]), 2048, 0.017) == (2048, 0.017)


def test_too_sparse_fill_refused_and_a_loose_pack_is_not_a_solid():
    cube = Box([0, 0, 0.3], [0.3, 0.3, 0.3])                   # the 20 mm cube scaled to 0.6 m
    with pytest.raises(ValueError) as e:
        packing.element_size(cube, 500, 0.017)
    assert str(e.value).startswith("too sparse for a bonded solid: 500 elements of radius 0.017 m fill 4.8% of "
                                   "the volume 0.216 m^3, less than 15%: use at least ")
    pr = packing.fill(cube, 500, 0.017, seed=0, max_iterations=50)
    with pytest.raises(ValueError) as e:
        packing.check_solid(pr)
    assert str(e.value).startswith(f"not a bonded solid: {pr.stats['springs']} springs for 500 elements")
    dense = packing.fill(Box([0, 0, 0], [0.1, 0.1, 0.1]), 250, 0.017, seed=0)
    packing.check_solid(dense)
    assert dense.stats["bonded_parts"] == 1 and dense.stats["isolated_elements"] == 0


def test_loose_elements_warned_split_solid_refused():
    pos = np.zeros((10, 3))
    chain = np.array([(i, j) for i in range(9) for j in range(i + 1, 9)])       # 9 bonded, 1 loose
    pr = packing.PackResult(pos, chain, 0.01, {"springs": len(chain), "springs_per_element": 2 * len(chain) / 10})
    with pytest.warns(UserWarning, match=r"wall: 1 element\(s\) not bonded to the main part: 36 springs for 10 "
                                         r"elements \(7.20 per element.*1 element\(s\) without a spring, 1 bonded"):
        packing.check_solid(pr, "wall")
    halves = np.array([(i, j) for i in range(5) for j in range(i + 1, 5)] +
                      [(i, j) for i in range(5, 10) for j in range(i + 1, 10)])
    pr = packing.PackResult(pos, halves, 0.01, {"springs": len(halves), "springs_per_element": 4.0})
    with pytest.raises(ValueError, match=r"not a bonded solid: .* 2 bonded part\(s\) \(largest 5 elements\)"):
        packing.check_solid(pr)


# ------------------------------------------------------------------ BVH against brute force

@pytest.mark.parametrize("which", ["icosphere", "union"])
def test_bvh_queries_equal_brute_force(which):
    v, t = Sphere([0.1, 0, 0], 0.7).triangle_mesh(3) if which == "icosphere" else _l_union()
    m = TriangleMesh(v, t)
    rng = np.random.default_rng(3)
    lo, hi = m.bounds()
    p = lo - 0.2 + (hi - lo + 0.4) * rng.random((5000, 3))
    # points on faces, edges and vertices too
    p = np.vstack([p, v, 0.5 * (v[t[:, 0]] + v[t[:, 1]]), v[t].mean(axis=1) + 1e-3 * rng.normal(size=(len(t), 3))])
    cp, tri, sd = MeshBVH(v, t).query(p)
    bc, _, w = _mesh_query(p, v, t, m._fn)
    d = np.linalg.norm(p - bc, axis=1)
    assert np.allclose(np.abs(sd), d, rtol=0, atol=1e-12)
    off = d > 1e-9
    assert np.array_equal((sd <= 0)[off], (w > 0.5)[off])
    assert np.allclose(np.linalg.norm(p - cp, axis=1), np.abs(sd), atol=1e-12)
    cpn, n = m.closest_point_and_normal(p[off])
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.all((m.signed_distance(cpn + 1e-6 * n) > 0)[np.abs(sd[off]) > 1e-3])


def test_non_convex_mesh_packs_inside_with_springs_inside():
    v, t = _l_union()
    m = TriangleMesh(v, t)
    assert not m.is_convex
    n, r = packing.element_size(m, 400, 0)
    pr = packing.fill(m, n, r, seed=2)
    assert np.all(m.signed_distance(pr.positions) <= -r + 1e-9)
    packing.check_solid(pr)


def test_hints_change_speed_not_results():
    v, t = _l_union()
    b = MeshBVH(v, t)
    rng = np.random.default_rng(5)
    p = rng.uniform(-0.2, 1.7, (3000, 3))
    cp, tri, sd = b.query(p)
    hints = np.where(rng.random(3000) < 0.5, rng.integers(0, len(t), 3000), -1)   # good, bad or none
    for h in (tri, hints):
        c2, t2, s2 = b.query(p, h)
        assert np.array_equal(s2, sd) and np.allclose(c2, cp, atol=1e-15)


def test_radius_derived_for_a_thin_shape_is_reachable():
    wall = Box([0, 0, 0], [0.5, 0.01, 0.5])                    # 0.02 m thick
    n, r = packing.element_size(wall, 500, 0)
    assert n == 500 and n <= packing.max_elements(wall, r)
    assert n * 4 / 3 * np.pi * r ** 3 / wall.volume < packing.DEFAULT_FRACTION


def test_sample_bunny_scene_is_listed_and_placed():
    assert "bunny_ball" in scene.list_scenes()
    cfg = scene.load_scene_file(scene.scene_path("bunny_ball"))
    o = cfg.objects[0]
    s = scene.make_shape(o, cfg.base_dir)
    lo, hi = s.bounds()
    assert np.ptp(s.vertices, axis=0).max() == pytest.approx(0.7)
    assert lo[2] == pytest.approx(0.0, abs=1e-3) and not s.is_convex     # z up, on the floor
    n, r = packing.element_size(s, o.elements, o.element_radius, o.packing_fraction)
    assert n == 2048 and 0.015 < r < 0.018
    ball = cfg.objects[1]
    # the ball flies along +y at the height of the bunny's body and meets it
    assert ball.velocity[1] > 0 and lo[2] < ball.center[2] < hi[2] and ball.center[1] < lo[1]
    assert s.contains([[ball.center[0], 0.0, ball.center[2]]])[0]


def test_a_fill_just_above_the_estimate_is_packed_with_a_warning():
    """Table 1's 256-element row (the paper's wall at the paper's density, r = 0.034 m) is above
    max_elements but far from impossible: warned about, packed; 1.5x the estimate is refused."""
    wall = Box([0, 0, 0.5], [0.5, 0.04, 0.5])
    cap = packing.max_elements(wall, 0.034)
    assert cap < 256 < packing.IMPOSSIBLE_OVER_CAP * cap
    with pytest.warns(UserWarning, match=r"dense fill, packed with overlaps: 256 elements of radius 0.034 m"):
        assert packing.element_size(wall, 256, 0.034) == (256, 0.034)
    with pytest.raises(ValueError, match="impossible fill"):
        packing.element_size(wall, int(packing.IMPOSSIBLE_OVER_CAP * cap) + 1, 0.034)
