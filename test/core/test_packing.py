"""Fill + relax + Delaunay springs (Sect. 3.1.1)."""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from destruction_sim.core import packing
from destruction_sim.core.shapes import Box, Cylinder, Sphere, TriangleMesh



@pytest.fixture(scope="module")
def box_pack():
    shape = Box([0, 0, 0.2], [0.2, 0.04, 0.2])
    return shape, packing.fill(shape, 256, 0.017, seed=5)


def l_shape_mesh():
    """Non-convex L-shaped prism (volume 3), as a closed outward mesh."""
    poly = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    n = len(poly)
    v = np.vstack([np.c_[poly, np.zeros(n)], np.c_[poly, np.ones(n)]])
    tris = []
    for i in range(n):
        j = (i + 1) % n
        tris += [[i, j, n + j], [i, n + j, n + i]]
    for a, b, c in [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]:
        tris += [[a, c, b], [n + a, n + b, n + c]]
    return TriangleMesh(v, np.array(tris))


def test_elements_inside_and_relaxed(box_pack):
    shape, pr = box_pack
    assert pr.positions.shape == (256, 3) and pr.positions.dtype == np.float64
    # every sphere inside the surface (projection step), up to round-off
    assert np.all(shape.signed_distance(pr.positions) <= -0.017 + 1e-9)
    st = pr.stats
    for k in ("max_overlap", "mean_overlap", "springs_per_element", "relax_iterations", "criterion", "stop_reason"):
        assert k in st
    assert st["max_overlap"] < 0.15 * 0.017        # relaxed: overlaps a few % of r
    assert st["mean_overlap"] < st["max_overlap"]
    assert 4 < st["springs_per_element"] < 16
    assert st["min_springs_per_element"] >= 1


def test_springs_are_short_delaunay_edges(box_pack):
    shape, pr = box_pack
    s = pr.springs
    assert s.dtype == np.int64 and np.all(s[:, 0] < s[:, 1])
    assert len(np.unique(s, axis=0)) == len(s)
    tri = Delaunay(pr.positions, qhull_options="QJ Qbb Qc")
    e = set()
    for simp in tri.simplices:
        for a in range(4):
            for b in range(a + 1, 4):
                e.add((min(simp[a], simp[b]), max(simp[a], simp[b])))
    assert set(map(tuple, s.tolist())) <= e
    L = np.linalg.norm(pr.positions[s[:, 1]] - pr.positions[s[:, 0]], axis=1)
    assert L.max() <= 1.6 * 0.034 + 1e-12
    # every Delaunay edge short enough is a spring (nothing else removed for a convex box)
    short = {ab for ab in e if np.linalg.norm(pr.positions[ab[1]] - pr.positions[ab[0]]) <= 1.6 * 0.034}
    assert short == set(map(tuple, s.tolist()))


def test_deterministic_for_a_seed():
    shape = Sphere([0, 0, 0], 0.14)
    a = packing.fill(shape, 128, 0.017, seed=3)
    b = packing.fill(shape, 128, 0.017, seed=3)
    c = packing.fill(shape, 128, 0.017, seed=4)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.springs, b.springs)
    assert not np.array_equal(a.positions, c.positions)


def test_non_convex_shape_gets_no_spring_across_the_outside():
    m = l_shape_mesh()
    pr = packing.fill(m, 400, 0.09, seed=1, max_spring_length=4.0)  # long edges allowed on purpose
    assert m.contains(pr.positions).all()
    p = pr.positions
    t = np.linspace(0, 1, 33)
    seg = p[pr.springs[:, 0], None, :] + t[None, :, None] * (p[pr.springs[:, 1]] - p[pr.springs[:, 0]])[:, None, :]
    inside = m.contains(seg.reshape(-1, 3)).reshape(len(pr.springs), -1)
    assert inside.mean() > 0.995  # at most grazing edges between the 8 tested samples
    # without the test the notch would be bridged
    e_all = packing.delaunay_springs(p, Box([1, 1, 0.5], [1, 1, 0.5]), 0.09, 4.0, 0)
    seg = p[e_all[:, 0], None, :] + t[None, :, None] * (p[e_all[:, 1]] - p[e_all[:, 0]])[:, None, :]
    assert not m.contains(seg.reshape(-1, 3)).reshape(len(e_all), -1).all(axis=1).all()


def test_invalid_fill_arguments():
    with pytest.raises(ValueError):
        packing.fill(Cylinder([0, 0, 0], 0.1, 0.1), 0, 0.01, seed=0)
    with pytest.raises(ValueError):
        packing.fill(Cylinder([0, 0, 0], 0.1, 0.1), 10, -0.01, seed=0)
    with pytest.raises(ValueError, match="does not fit"):
        packing.fill(Box([0, 0, 0], [0.01, 0.01, 0.01]), 10, 0.05, seed=0)
