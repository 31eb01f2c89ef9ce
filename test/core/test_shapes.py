"""Closed surfaces: inside tests, distances, meshes, file reading and refusal of bad meshes."""

import struct

import numpy as np
import pytest

from destruction_sim.core.shapes import Box, Cylinder, MeshError, Sphere, TriangleMesh, validate_mesh

SHAPES = [
    Box([0.1, -0.2, 0.3], [0.5, 0.04, 0.3]),
    Sphere([0.0, 0.1, 0.2], 0.3),
    Cylinder([0.2, 0.0, 0.5], 0.13, 0.75),
]


def _mesh_volume(v, t):
    return float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6)


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: type(s).__name__)
def test_inside_distance_and_closest_point_agree(shape):
    rng = np.random.default_rng(0)
    lo, hi = shape.bounds()
    p = lo - 0.1 + (hi - lo + 0.2) * rng.random((4000, 3))
    sd = shape.signed_distance(p)
    assert np.array_equal(shape.contains(p), sd <= 0)
    cp, n = shape.closest_point_and_normal(p)
    # the closest point lies on the surface, at |sd| from p, and the normal is unit outward
    assert np.allclose(np.abs(shape.signed_distance(cp)), 0, atol=1e-9)
    assert np.allclose(np.linalg.norm(p - cp, axis=1), np.abs(sd), atol=1e-9)
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.all(shape.signed_distance(cp + 1e-4 * n) > 0)
    assert np.all(shape.signed_distance(cp - 1e-4 * n) < 0)
    # Monte Carlo volume
    box_vol = np.prod(hi - lo + 0.2)
    assert shape.volume == pytest.approx(box_vol * np.mean(sd <= 0), rel=0.08)


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: type(s).__name__)
def test_triangle_mesh_closed_outward_and_close_to_volume(shape):
    v, t = shape.triangle_mesh()
    assert v.dtype == np.float64 and t.dtype == np.int64
    validate_mesh(v, t, "generated")  # closed, manifold, consistently outward
    assert _mesh_volume(v, t) == pytest.approx(shape.volume, rel=0.03)
    assert _mesh_volume(v, t) <= shape.volume * (1 + 1e-12)  # inscribed for curved shapes
    m = TriangleMesh(v, t)
    rng = np.random.default_rng(1)
    lo, hi = shape.bounds()
    p = lo + (hi - lo) * rng.random((500, 3))
    far = np.abs(shape.signed_distance(p)) > 0.02
    assert np.array_equal(m.contains(p)[far], shape.contains(p)[far])


def test_box_planes_define_the_box():
    b = SHAPES[0]
    n, d = b.planes()
    rng = np.random.default_rng(2)
    p = rng.uniform(-1, 1, (3000, 3))
    assert np.array_equal(np.all(p @ n.T <= d, axis=1), b.contains(p))


@pytest.mark.parametrize("shape", SHAPES[1:], ids=lambda s: type(s).__name__)
def test_curved_planes_are_the_mesh_polytope(shape):
    n, d = shape.planes()
    v, _ = shape.triangle_mesh()
    assert np.all(v @ n.T <= d + 1e-9)
    assert np.allclose(np.linalg.norm(n, axis=1), 1)


def _cube(path_dir, name="cube.obj", tris=None, flip=False):
    v = Box([0, 0, 0], [0.5, 0.5, 0.5]).triangle_mesh()[0]
    t = Box([0, 0, 0], [0.5, 0.5, 0.5]).triangle_mesh()[1] if tris is None else tris
    if flip:
        t = t[:, ::-1]
    p = path_dir / name
    with open(p, "w") as f:
        for x in v:
            f.write(f"v {x[0]} {x[1]} {x[2]}\n")
        for x in t:
            f.write(f"f {x[0] + 1} {x[1] + 1} {x[2] + 1}\n")
    return p


def test_obj_and_stl_ascii_and_binary(tmp_path):
    m = TriangleMesh.from_file(_cube(tmp_path))
    assert m.volume == pytest.approx(1.0)
    assert m.is_convex
    v, t = m.vertices, m.triangles
    tri = v[t]
    # ascii STL
    pa = tmp_path / "cube_ascii.stl"
    with open(pa, "w") as f:
        f.write("solid cube\n")
        for a in tri:
            f.write(" facet normal 0 0 0\n  outer loop\n")
            for x in a:
                f.write(f"   vertex {x[0]} {x[1]} {x[2]}\n")
            f.write("  endloop\n endfacet\n")
        f.write("endsolid cube\n")
    assert TriangleMesh.from_file(pa).volume == pytest.approx(1.0)
    # binary STL
    pb = tmp_path / "cube_bin.stl"
    with open(pb, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(tri)))
        for a in tri:
            f.write(struct.pack("<12fH", 0, 0, 0, *a.ravel().tolist(), 0))
    mb = TriangleMesh.from_file(pb)
    assert mb.volume == pytest.approx(1.0)
    assert mb.contains([[0, 0, 0]])[0] and not mb.contains([[0.6, 0, 0]])[0]
    assert mb.signed_distance([[0, 0, 0]])[0] == pytest.approx(-0.5)
    assert mb.signed_distance([[1.0, 0, 0]])[0] == pytest.approx(0.5)
    n, d = mb.planes()
    assert len(n) == 6


def test_bad_meshes_are_refused_naming_file_and_defect(tmp_path):
    t = Box([0, 0, 0], [0.5, 0.5, 0.5]).triangle_mesh()[1]
    cases = {
        "not closed": _cube(tmp_path, "open.obj", tris=t[:-1]),
        "inverted": _cube(tmp_path, "inverted.obj", flip=True),
        "non-manifold": _cube(tmp_path, "nonmanifold.obj", tris=np.vstack([t, [[0, 1, 6]]])),
        "inconsistently oriented": _cube(tmp_path, "flipped_one.obj",
                                         tris=np.vstack([t[:-1], t[-1:, ::-1]])),
    }
    for defect, path in cases.items():
        with pytest.raises(MeshError) as e:
            TriangleMesh.from_file(path)
        assert str(path) in str(e.value) and defect in str(e.value), str(e.value)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(MeshError, match="empty"):
        TriangleMesh.from_file(empty)
    with pytest.raises(MeshError, match="no such file"):
        TriangleMesh.from_file(tmp_path / "missing.stl")
    assert issubclass(MeshError, ValueError)


def l_shape_mesh():
    """A non-convex L-shaped prism (two unit cubes of an L), as a closed mesh."""
    b1 = Box([0.5, 0.5, 0.5], [0.5, 0.5, 0.5])
    # build from a 2D L polygon extruded in z
    poly = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    n = len(poly)
    v = np.vstack([np.c_[poly, np.zeros(n)], np.c_[poly, np.ones(n)]])
    tris = []
    for i in range(n):
        j = (i + 1) % n
        tris += [[i, j, n + j], [i, n + j, n + i]]
    # caps (fan from vertex 0 works: L polygon is star-shaped from (0,0)... use explicit)
    cap = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    for a, b, c in cap:
        tris.append([a, c, b])
        tris.append([n + a, n + b, n + c])
    del b1
    return TriangleMesh(v, np.array(tris))


def test_non_convex_mesh():
    m = l_shape_mesh()
    assert not m.is_convex
    assert m.volume == pytest.approx(3.0)
    assert m.contains([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 1.5, 0.5]]).all()
    assert not m.contains([[1.5, 1.5, 0.5]])[0]
    with pytest.raises(ValueError):
        m.planes()


def test_invalid_shape_arguments():
    with pytest.raises(ValueError):
        Box([0, 0, 0], [1, -1, 1])
    with pytest.raises(ValueError):
        Sphere([0, 0, np.nan], 1)
    with pytest.raises(ValueError):
        Cylinder([0, 0, 0], 0, 1)
