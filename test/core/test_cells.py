"""Voronoi cells clipped to convex and non-convex surfaces (Sect. 3.4)."""
import numpy as np
import pytest

from destruction_sim.core.cells import NO_ELEMENT, compute_cells, merge_cell_geometries


def box_mesh(lo, hi):
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


def l_mesh():
    """L-shaped prism: [0,1]x[0,0.5]x[0,0.2] union [0,0.5]x[0,1]x[0,0.2]; volume 0.15."""
    m3 = pytest.importorskip("manifold3d")
    a = m3.Manifold.cube((1.0, 0.5, 0.2))
    b = m3.Manifold.cube((0.5, 1.0, 0.2))
    m = (a + b).to_mesh64()
    return np.asarray(m.vert_properties)[:, :3].copy(), np.asarray(m.tri_verts).astype(np.int64)


def in_l(p, eps=0.0):
    """Inside the L (eps > 0: closed, grown by eps)."""
    return (p[:, 2] > -eps) & (p[:, 2] < 0.2 + eps) & (p[:, 0] > -eps) & (p[:, 1] > -eps) & (
        ((p[:, 0] < 1 + eps) & (p[:, 1] < 0.5 + eps)) | ((p[:, 0] < 0.5 + eps) & (p[:, 1] < 1 + eps)))


def mesh_volume(v, t):
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0


def check_common(g, centres, convex):
    n = len(centres)
    world = g.world_vertices()
    fo = g.face_vertex_offsets.astype(np.int64)
    face_owner = np.repeat(np.arange(n), g.face_counts)
    # faces: CCW from outside == the stored unit normal; convex cells: normal points away from the centre
    for f in range(len(g.face_normals)):
        ids = g.face_vertex_indices[fo[f]:fo[f + 1]].astype(np.int64)
        p = world[ids]
        newell = 0.5 * np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
        area = np.linalg.norm(newell)
        assert area == pytest.approx(g.face_areas[f], rel=1e-9)
        assert np.dot(newell / area, g.face_normals[f]) > 1 - 1e-6
        assert np.linalg.norm(g.face_normals[f]) == pytest.approx(1.0)
        # all vertices lie in the face's plane
        assert np.max(np.abs((p - p.mean(axis=0)) @ g.face_normals[f])) < 1e-7
        if convex:
            assert np.dot(p.mean(axis=0) - centres[face_owner[f]], g.face_normals[f]) > 0
        # vertices of a face belong to the face's owner
        assert np.all(ids >= g.cell_vertex_offsets[face_owner[f]])
        assert np.all(ids < g.cell_vertex_offsets[face_owner[f] + 1])
    # neighbour relation symmetric, shared polygon has the same area and opposite normal
    pair_area = {}
    for f, (i, j) in enumerate(zip(face_owner, g.face_neighbors)):
        if j >= 0:
            pair_area[(i, int(j))] = pair_area.get((i, int(j)), 0.0) + g.face_areas[f]
            np.testing.assert_allclose(g.face_normals[f], (centres[j] - centres[i]) / np.linalg.norm(centres[j] - centres[i]), atol=1e-9)
    for (i, j), a in pair_area.items():
        assert (j, i) in pair_area, f"face {i}->{j} has no partner"
        assert pair_area[(j, i)] == pytest.approx(a, rel=1e-6, abs=1e-12)
    # vertex sharing: <= 4 elements, owner first, equidistant, offsets consistent
    owner = np.repeat(np.arange(n), np.diff(g.cell_vertex_offsets.astype(np.int64)))
    assert np.all(g.vertex_elements[:, 0] == owner)
    for s in range(4):
        used = g.vertex_elements[:, s] != NO_ELEMENT
        e = g.vertex_elements[used, s].astype(np.int64)
        np.testing.assert_allclose(centres[e] + g.vertex_relative[used, s], world[used], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(g.vertex_relative[used, s], axis=1),
                                   np.linalg.norm(g.vertex_relative[used, 0], axis=1), atol=1e-6)
        assert np.all(g.vertex_relative[~used, s] == 0)
    # no vertex is nearer to another centre than to its owner (it lies in the owner's cell)
    d = np.linalg.norm(world[:, None, :] - centres[None, :, :], axis=2)
    assert np.all(d.min(axis=1) >= np.linalg.norm(g.vertex_positions, axis=1) - 1e-9)


def test_box_volumes_sum_and_structure():
    rng = np.random.default_rng(1)
    v, t = box_mesh((0, 0, 0), (1.0, 1.0, 0.08))
    c = rng.uniform((0.01, 0.01, 0.005), (0.99, 0.99, 0.075), (300, 3))
    springs = np.array([[0, 1], [2, 3], [5, 4]])
    g = compute_cells(c, v, t, springs=springs)
    assert g.convex
    assert np.all(g.cell_volumes > 0)
    assert g.cell_volumes.sum() == pytest.approx(0.08, rel=1e-6)
    assert len(g.cell_face_offsets) == 301 and len(g.cell_vertex_offsets) == 301
    assert g.face_count(7) == len(g.cell_face_normals(7)) == g.face_counts[7] >= 4
    check_common(g, c, convex=True)
    # generic position: interior vertices are shared by exactly 4 elements, none by more
    assert g.vertex_share_count.max() <= 4
    on_surface = np.isin(np.arange(len(g.vertex_positions)),
                         g.face_vertex_indices[np.repeat(g.face_neighbors < 0, np.diff(g.face_vertex_offsets.astype(np.int64)))])
    interior = (~on_surface)
    assert interior.any()
    assert np.all(g.vertex_share_count[interior] == 4)
    # springs show up on the faces between their elements (if the elements are neighbours)
    fo = np.repeat(np.arange(300), g.face_counts)
    for s, (a, b) in enumerate(springs):
        sel = ((fo == a) & (g.face_neighbors == b)) | ((fo == b) & (g.face_neighbors == a))
        assert np.all(g.face_springs[sel] == s)
    assert np.all(g.face_springs[g.face_neighbors < 0] == -1)


def test_cubic_lattice_is_degenerate_but_exact():
    xs = (np.arange(4) + 0.5) / 4
    c = np.array(np.meshgrid(xs, xs, xs, indexing="ij")).reshape(3, -1).T
    v, t = box_mesh((0, 0, 0), (1, 1, 1))
    for convex in (True, False):
        g = compute_cells(c, v, t, convex=convex)
        np.testing.assert_allclose(g.cell_volumes, 1 / 64, rtol=1e-9)
        assert np.all(g.face_counts == 6)
        assert np.all(np.diff(g.cell_vertex_offsets.astype(np.int64)) == 8)  # cube corners merged
        check_common(g, c, convex=True)
        # interior cube corners are shared by 8 cells; 4 kept: owner + its 3 face neighbours
        assert g.vertex_share_count.max() == 8
        fo = np.repeat(np.arange(64), g.face_counts)
        for v_ in np.nonzero(g.vertex_share_count == 8)[0]:
            own = g.vertex_elements[v_, 0]
            nbrs = set(g.face_neighbors[fo == own].tolist())
            assert set(g.vertex_elements[v_, 1:].tolist()) <= nbrs


def test_l_shape_non_convex_volumes_sum():
    v, t = l_mesh()
    vol = mesh_volume(v, t)
    assert vol == pytest.approx(0.15, rel=1e-12)
    rng = np.random.default_rng(3)
    p = rng.uniform((0, 0, 0), (1, 1, 0.2), (4000, 3))
    c = p[in_l(p)][:250]
    g = compute_cells(c, v, t)
    assert not g.convex
    assert np.all(g.cell_volumes > 0)
    assert g.cell_volumes.sum() == pytest.approx(vol, rel=1e-6)
    check_common(g, c, convex=False)
    assert g.vertex_share_count.max() <= 5  # general position up to tolerance
    # every vertex of every cell lies inside (or on) the L
    w = g.world_vertices()
    assert np.all(in_l(w, eps=1e-9))
    assert not np.all(in_l(w + [0.02, 0.02, 0], eps=1e-9))  # the check itself can fail
    # cells near the inner corner got clipped: some cell has a surface face not on the bounding box
    fo = np.repeat(np.arange(len(c)), g.face_counts)
    surf = g.face_neighbors < 0
    inner = surf & (np.abs(g.face_normals @ np.array([1.0, 0, 0]) - 1) < 1e-9)
    cx = np.array([g.world_vertices()[g.face_vertex_indices[g.face_vertex_offsets[f]]][0] for f in np.nonzero(inner)[0]])
    assert np.any(np.abs(cx - 0.5) < 1e-9)
    del fo


def test_convex_flag_matches_clipping_paths():
    # a thin slab like the paper's wall: many near-degenerate tiny faces, which the
    # manifold path must survive (it once built a non-manifold cell mesh from them)
    rng = np.random.default_rng(0)
    v, t = box_mesh((-0.2, 0, 0), (0.3, 0.4, 0.04))
    c = rng.uniform((-0.19, 0.01, 0.005), (0.29, 0.39, 0.035), (400, 3))
    a = compute_cells(c, v, t, convex=True)
    b = compute_cells(c, v, t, convex=False)
    assert b.cell_volumes.sum() == pytest.approx(0.5 * 0.4 * 0.04, rel=1e-9)
    np.testing.assert_allclose(a.cell_volumes, b.cell_volumes, rtol=1e-9)
    np.testing.assert_array_equal(a.face_counts, b.face_counts)


def test_merge_offsets_ids():
    rng = np.random.default_rng(2)
    v, t = box_mesh((0, 0, 0), (1, 1, 1))
    g1 = compute_cells(rng.uniform(0.05, 0.95, (20, 3)), v, t)
    g2 = compute_cells(rng.uniform(0.05, 0.95, (10, 3)) + 2, v + 2, t)
    m = merge_cell_geometries([g1, g2])
    assert m.n_elements == 30
    assert m.cell_volumes.sum() == pytest.approx(2.0)
    assert m.face_count(25) == g2.face_count(5)
    nb = m.face_neighbors[m.cell_face_offsets[20]:]
    assert np.all((nb == -1) | (nb >= 20))


def test_outside_centre_rejected():
    v, t = box_mesh((0, 0, 0), (1, 1, 1))
    with pytest.raises(ValueError):
        compute_cells(np.array([[0.5, 0.5, 0.5], [0.2, 0.2, 0.2], [1.5, 0.5, 0.5], [0.7, 0.3, 0.6], [0.1, 0.8, 0.3]]), v, t)


def test_tessellated_sphere_many_planes():
    m3 = pytest.importorskip("manifold3d")
    m = m3.Manifold.sphere(0.3, 48).to_mesh64()
    v = np.asarray(m.vert_properties)[:, :3].copy()
    t = np.asarray(m.tri_verts).astype(np.int64)
    vol = mesh_volume(v, t)
    rng = np.random.default_rng(4)
    p = rng.uniform(-0.28, 0.28, (3000, 3))
    c = p[np.linalg.norm(p, axis=1) < 0.27][:200]
    g = compute_cells(c, v, t)
    assert g.convex
    assert len(t) > 1000
    assert g.cell_volumes.sum() == pytest.approx(vol, rel=1e-6)
    check_common(g, c, convex=True)
    # surface faces lie on the sphere's facets: their vertices are at radius <= 0.3
    assert np.linalg.norm(g.world_vertices(), axis=1).max() <= 0.3 + 1e-9


def test_manifold_path_survives_dropped_tiny_faces():
    """Regression: part of the paper's wall (2048 random centres in 1 x 1 x 0.08) where one
    convex cell had a sub-tolerance face; building its mesh from the kept polygons left a
    hole and manifold3d refused it (NotManifold).  The hull-based cell mesh is closed."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.08])
    v, t = box_mesh(lo, hi)
    c = np.random.default_rng(0).uniform(lo + 0.01, hi - 0.01, (2048, 3))
    d = np.linalg.norm(c - c[961], axis=1)
    sub = c[np.argsort(d)[:63]]
    a = compute_cells(sub, v, t, convex=True)
    b = compute_cells(sub, v, t, convex=False)
    assert b.cell_volumes.sum() == pytest.approx(0.08, rel=1e-9)
    np.testing.assert_allclose(a.cell_volumes, b.cell_volumes, rtol=1e-7)


def test_inside_cells_skip_the_boolean_with_the_same_result():
    import manifold3d as m3

    solid = m3.Manifold.sphere(1.0, 48) - m3.Manifold.cube([1.2, 1.2, 1.2]).translate([0.3, 0.3, 0.3])
    m = solid.to_mesh64()
    v = np.asarray(m.vert_properties)[:, :3].copy()
    t = np.asarray(m.tri_verts).astype(np.int64)
    from destruction_sim.core.shapes import TriangleMesh

    shape = TriangleMesh(v, t)
    rng = np.random.default_rng(4)
    p = rng.uniform(-1, 1, (4000, 3))
    c = p[shape.signed_distance(p) < -0.05][:300]
    fast = compute_cells(c, v, t, convex=False)
    plain = compute_cells(c, v, t, convex=False, skip_inside=False)
    assert np.allclose(fast.cell_volumes, plain.cell_volumes, rtol=1e-9, atol=1e-15)
    assert fast.cell_volumes.sum() == pytest.approx(shape.volume, rel=1e-6)
    for i in range(len(c)):
        a = sorted(fast.face_neighbors[fast.cell_face_offsets[i]:fast.cell_face_offsets[i + 1]].tolist())
        b = sorted(plain.face_neighbors[plain.cell_face_offsets[i]:plain.cell_face_offsets[i + 1]].tolist())
        assert a == b, i
    # some cells did skip it: far enough inside
    rad = np.array([np.linalg.norm(fast.vertex_positions[fast.cell_vertex_offsets[i]:fast.cell_vertex_offsets[i + 1]],
                                   axis=1).max() for i in range(len(c))])
    assert np.sum(-shape.signed_distance(c) > rad * 1.01) > 20
