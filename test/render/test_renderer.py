"""Renderer (llvmpipe via EGL here): eq. (8) crack-free meshes, spring breaks, weight-texture
updates, debris, dust, golden images, determinism.  All measured on rendered images or on the
vertex shader's own output (transform feedback)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from render_scenes import wall  # noqa: E402

moderngl = pytest.importorskip("moderngl")

from destruction_sim.render.camera import Camera  # noqa: E402
from destruction_sim.render.renderer import (DebrisFrame, DustFrame, Renderer, RenderParams,  # noqa: E402
                                              eq8_positions)
from destruction_sim.render.video import read_png, write_png  # noqa: E402

GOLDEN = Path(__file__).resolve().parent / "golden"
BG = (1.0, 0.0, 1.0)            # magenta: no lit mesh pixel can be exactly this
BG8 = np.array([255, 0, 255], np.uint8)
W, H = 320, 180


@pytest.fixture(scope="module")
def ctx():
    try:
        c = moderngl.create_standalone_context(backend="egl")
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no EGL context: {e}")
    yield c
    c.release()


@pytest.fixture(scope="module")
def scene():
    return wall(n=48, seed=1)


def front_camera(g, w=W, h=H):
    lo, hi = g.world_vertices().min(0), g.world_vertices().max(0)
    c = 0.5 * (lo + hi)
    return Camera.orbit(c, 1.0, azimuth_deg=-90.0, elevation_deg=0.0, fov_y_deg=30.0, near=0.3, far=3.0)


@pytest.fixture(scope="module")
def flat(ctx, scene):
    g, sp = scene
    r = Renderer(W, H, camera=front_camera(g), params=RenderParams(background=BG, floor=False), ctx=ctx)
    r.set_geometry(g, sp)
    return r


def rest(g):
    return g.centres.copy(), np.tile([0.0, 0.0, 0.0, 1.0], (g.n_elements, 1))


def perturbed(g, seed=3, offset=0.002, angle=0.06):
    rng = np.random.default_rng(seed)
    p = g.centres + rng.normal(0.0, offset, g.centres.shape)
    q = Rotation.from_rotvec(rng.normal(0.0, angle, (g.n_elements, 3))).as_quat()  # x y z w
    return p, q


def is_bg(img):
    return np.all(img == BG8, axis=2)


def holes_inside(img, silhouette, erode_px):
    inner = ndimage.binary_erosion(silhouette, iterations=erode_px)
    assert inner.sum() > 0.5 * silhouette.sum()
    return is_bg(img) & inner, inner


# ----------------------------------------------------------------------------- eq. (8)

def test_eq8_is_crack_free_where_rigid_drawing_cracks(flat, scene):
    g, _ = scene
    sil = ~is_bg(flat.render(*rest(g)))
    p, q = perturbed(g)
    # boundary moves by <= offset + angle * cell size ~ 3-4 mm ~ 2 px here: erode by 4
    holes8, inner = holes_inside(flat.render(p, q), sil, 4)
    holes_naive, _ = holes_inside(flat.render(p, q, naive=True), sil, 4)
    assert holes8.sum() == 0, f"eq. (8) left {holes8.sum()} background pixels inside the wall"
    assert holes_naive.sum() > 50, f"rigid drawing should crack, found {holes_naive.sum()} holes"


def test_culling_sealed_interior_faces_opens_no_hole(flat, scene):
    g, sp = scene
    p, q = perturbed(g, seed=9)
    intact = np.ones(len(sp), bool)
    intact[::5] = False
    act = np.ones(g.n_elements, bool)
    act[[4, 20]] = False
    imgs, drawn = [], []
    for cull in (True, False):
        flat.params.cull_hidden_faces = cull
        imgs.append(flat.render(p, q, active=act, springs_intact=intact))
        drawn.append(flat.n_drawn_triangles)
    flat.params.cull_hidden_faces = True
    flat.update_springs(np.ones(len(sp), bool))
    flat.render(*rest(g))
    at_rest = flat.n_drawn_triangles
    assert drawn[0] < drawn[1] == flat.n_triangles
    assert at_rest < 0.5 * flat.n_triangles
    # no hole opens, and at most a few pixels differ (measured: 2 of 57600 here, a face seen
    # edge-on at a crack rim where a culled face and its neighbour's copy z-fight differently)
    assert not np.any(is_bg(imgs[0]) & ~is_bg(imgs[1]))
    assert (np.abs(imgs[0].astype(int) - imgs[1]).sum(axis=2) > 0).mean() < 5e-4


def test_eq8_copies_of_shared_vertices_coincide_bitwise(flat, scene):
    g, _ = scene
    p, q = perturbed(g, seed=5)
    out = flat.eq8_vertex_positions(p, q)[:, :3]
    wv = g.world_vertices()
    pairs = cKDTree(wv).query_pairs(1e-9, output_type="ndarray")
    assert len(pairs) > len(wv) // 2
    assert np.array_equal(out[pairs[:, 0]], out[pairs[:, 1]])
    # and the shader agrees with the float64 reference
    ve, own, rel = flat.vertex_slots
    ref = eq8_positions(ve, rel, flat.weights, p, q, owner_slot=own)
    assert np.abs(out - ref).max() < 2e-6


def test_one_broken_spring_separates_exactly_its_two_meshes(flat, scene):
    g, sp = scene
    p, q = perturbed(g, seed=7)
    flat.update_springs(np.ones(len(sp), bool))
    before = flat.eq8_vertex_positions(p, q)[:, :3]
    # an interior spring with a face of decent size
    fs = g.face_springs
    cand = [s for s in np.unique(fs[fs >= 0]) if len(flat.vertices_of_spring(s)) >= 8]
    s = int(cand[len(cand) // 2])
    a, b = sp[s]
    intact = np.ones(len(sp), bool)
    intact[s] = False
    flat.update_springs(intact)
    try:
        after = flat.eq8_vertex_positions(p, q)[:, :3]
    finally:
        flat.update_springs(np.ones(len(sp), bool))
    moved = np.nonzero(np.any(after != before, axis=1))[0]
    # expected: the vertices of the two faces across spring s (owners a and b), nothing else
    fo = g.face_vertex_offsets
    faces = np.nonzero(fs == s)[0]
    expect = np.unique(np.concatenate([g.face_vertex_indices[fo[f]:fo[f + 1]] for f in faces]))
    owners = np.repeat(np.arange(g.n_elements), np.diff(g.cell_vertex_offsets.astype(int)))
    assert set(owners[expect]) == {a, b}
    assert np.array_equal(moved, expect)
    # a's and b's copies of each face vertex now differ
    wv = g.world_vertices()
    ia, ib = expect[owners[expect] == a], expect[owners[expect] == b]
    d, j = cKDTree(wv[ib]).query(wv[ia])
    assert np.all(d < 1e-9)
    gap = np.linalg.norm(after[ia] - after[ib[j]], axis=1)
    assert np.all(gap > 1e-5), gap.min()


def test_springs_broken_across_a_plane_open_a_gap_there_only(ctx, scene):
    g, sp = scene
    cam = front_camera(g)
    r = Renderer(W, H, camera=cam, params=RenderParams(background=BG, floor=False), ctx=ctx)
    r.set_geometry(g, sp)
    p0, q0 = rest(g)
    sil = ~is_bg(r.render(p0, q0))
    x0 = 0.2
    left = g.centres[:, 0] < x0
    cross = left[sp[:, 0]] != left[sp[:, 1]]
    dx = 0.01   # each half moves 1 cm: every crack face opens by 2 cm x cos(its normal, x)
    px_per_m = H / (2 * np.tan(np.radians(15)) * 1.0)
    erode = int(np.ceil(dx * px_per_m)) + 2
    p = p0.copy()
    p[left, 0] -= dx
    p[~left, 0] += dx

    def parts(img):
        lab, n = ndimage.label(~is_bg(img))
        return int((np.bincount(lab.ravel())[1:] > 50).sum())

    # intact: eq. (8) stretches the meshes, no gap, one piece
    img = r.render(p, q0)
    holes, inner = holes_inside(img, sil, erode)
    assert holes.sum() == 0 and parts(img) == 1
    r.update_springs(~cross)
    img = r.render(p, q0)
    holes, inner = holes_inside(img, sil, erode)
    assert holes.sum() > 0
    assert parts(img) == 2, "the two halves should be separated"
    # ... and only along the crack: holes lie between the extreme projections of the crack faces
    fo = g.face_vertex_offsets
    crack_faces = np.nonzero(np.isin(g.face_springs, np.nonzero(cross)[0]))[0]
    vids = np.concatenate([g.face_vertex_indices[f0:f1] for f0, f1 in zip(fo[crack_faces], fo[crack_faces + 1])])
    px = cam.project(g.world_vertices()[vids], W, H)[:, 0]
    ys, xs = np.nonzero(holes)
    margin = dx * px_per_m + 2
    assert xs.min() >= px.min() - margin and xs.max() <= px.max() + margin
    # and breaking springs elsewhere (not crossing the plane) opens nothing while the halves are
    # displaced only along the plane: restore, break random non-crossing springs
    r.update_springs(np.ones(len(sp), bool) & ~(~cross & (np.arange(len(sp)) % 3 == 0)))
    holes, _ = holes_inside(r.render(p, q0), sil, erode)
    assert holes.sum() == 0
    r.release_geometry()


# ----------------------------------------------------------------------------- weight texture

def test_update_springs_writes_only_the_texels_of_the_broken_faces(flat, scene):
    g, sp = scene
    flat.update_springs(np.ones(len(sp), bool))
    w0 = flat.read_weight_texture()
    assert np.all(w0 == flat.weights)
    rng = np.random.default_rng(11)
    with_face = np.unique(g.face_springs[g.face_springs >= 0])
    broken = rng.choice(with_face, 5, replace=False)
    intact = np.ones(len(sp), bool)
    intact[broken] = False
    n = flat.update_springs(intact)
    fo = g.face_vertex_offsets
    faces = np.nonzero(np.isin(g.face_springs, broken))[0]
    expect = np.unique(np.concatenate([g.face_vertex_indices[fo[f]:fo[f + 1]] for f in faces]))
    assert flat.stats["weight_vertices_off_face"] == 0
    assert n == len(expect)
    assert np.array_equal(np.sort(flat.last_weight_texels), expect)
    w1 = flat.read_weight_texture()
    assert np.all(w1 == flat.weights)
    changed = np.nonzero(np.any(w1 != w0, axis=1))[0]
    assert np.array_equal(changed, expect)   # every written texel changed, none outside
    # each written texel lost exactly the channel of the element across the broken face
    ve, own, _ = flat.vertex_slots
    owners = ve[np.arange(len(ve)), own]
    for v in expect:
        others = {int(b) if int(a) == owners[v] else int(a) for a, b in sp[broken] if owners[v] in (a, b)}
        lost = {int(ve[v, k]) for k in range(4) if w0[v, k] and not w1[v, k]}
        assert lost <= others and lost
    assert flat.update_springs(intact) == 0            # nothing changed: nothing written
    # on the GPU itself: poison every texel, change the springs back, and see exactly the texels
    # of the restored faces rewritten while the rest keep the poison
    tex = flat._weight_tex
    tex.write(np.full(tex.width * tex.height * 4, 77, np.uint8).tobytes())
    assert flat.update_springs(np.ones(len(sp), bool)) == len(expect)
    raw = np.frombuffer(tex.read(), np.uint8).reshape(-1, 4)[:len(w0)]
    rewritten = np.nonzero(np.all(raw != 77, axis=1))[0]
    assert np.array_equal(rewritten, expect)
    assert np.all(raw[np.setdiff1d(np.arange(len(w0)), expect)] == 77)
    assert np.all(raw[expect] == w0[expect] * 255)
    full = np.zeros((tex.width * tex.height, 4), np.uint8)
    full[:len(w0)] = w0 * 255
    tex.write(full.tobytes())
    flat.update_springs(intact)
    assert flat.update_springs(np.ones(len(sp), bool)) == len(expect)
    assert np.all(flat.read_weight_texture() == w0)


# ----------------------------------------------------------------------------- visibility, debris, dust

def test_inactive_elements_are_not_drawn(flat, scene):
    g, _ = scene
    p, q = rest(g)
    full = ~is_bg(flat.render(p, q))
    act = np.ones(g.n_elements, bool)
    act[: g.n_elements // 2] = False
    half = ~is_bg(flat.render(p, q, active=act))
    none = ~is_bg(flat.render(p, q, active=np.zeros(g.n_elements, bool)))
    assert none.sum() == 0
    assert 0.2 * full.sum() < half.sum() < 0.8 * full.sum()


def test_debris_is_the_source_cell_scaled_by_R_over_2r(ctx, scene):
    g, sp = scene
    r = Renderer(W, H, camera=front_camera(g), params=RenderParams(background=BG, floor=False), ctx=ctx)
    r.set_geometry(g, sp, radii=np.full(g.n_elements, 0.02))
    p, q = rest(g)
    off = np.zeros(g.n_elements, bool)
    areas = []
    for R in (0.02, 0.04):   # scale 0.5 and 1.0
        d = DebrisFrame(positions=[[0.2, -0.1, 0.2]], orientations=[[0, 0, 0, 1]], sizes=[R], source_elements=[10])
        areas.append((~is_bg(r.render(p, q, active=off, debris=d))).sum())
    assert areas[0] > 5
    assert 3.0 < areas[1] / areas[0] < 5.0     # area ~ scale^2 (perspective: slightly off 4)
    # at scale 1 with identity orientation, the debris covers what element 10's cell covers at rest
    only10 = np.zeros(g.n_elements, bool)
    only10[10] = True
    p10 = p.copy()
    p10[10] = [0.2, -0.1, 0.2]
    cell = ~is_bg(r.render(p10, q, active=only10))
    d = DebrisFrame(positions=[[0.2, -0.1, 0.2]], orientations=[[0, 0, 0, 1]], sizes=[0.04], source_elements=[10])
    deb = ~is_bg(r.render(p, q, active=off, debris=d))
    assert (cell ^ deb).sum() <= 0.02 * cell.sum() + 2
    r.release_geometry()


def dust_block(lo, hi, value=0.004, n=24, origin=(-0.1, -0.4, -0.05), size=0.6):
    h = size / n
    c = np.asarray(origin) + (np.arange(n) + 0.5)[:, None] * h
    x, y, z = np.meshgrid(c[:, 0], c[:, 1], c[:, 2], indexing="ij")
    m = (x > lo[0]) & (x < hi[0]) & (y > lo[1]) & (y < hi[1]) & (z > lo[2]) & (z < hi[2])
    return DustFrame(np.where(m, value, 0.0).astype(np.float32), origin=origin, cell_size=h)


def test_dust_is_composited_against_the_opaque_depth(flat, scene):
    g, _ = scene
    p, q = rest(g)
    base = flat.render(p, q)
    sil = ~is_bg(base)
    behind = flat.render(p, q, dust=dust_block((0.1, 0.08, 0.1), (0.3, 0.18, 0.3)))
    front = flat.render(p, q, dust=dust_block((0.1, -0.3, 0.1), (0.3, -0.05, 0.3)))
    assert np.array_equal(behind[sil], base[sil])         # hidden behind the wall
    assert np.abs(front[sil].astype(int) - base[sil]).sum(axis=1).astype(bool).sum() > 100
    assert flat.last_timings["dust"] > 0 and flat.last_timings["dust_light"] > 0
    empty = flat.render(p, q, dust=dust_block((0, 0, 0), (0, 0, 0)))
    assert np.array_equal(empty, base)


def test_dust_self_shadowing_darkens_away_from_the_light(ctx, scene):
    g, sp = scene
    d = dust_block((-1, -1, -1), (2, 2, 2), value=0.002, n=16)
    h = 0.6 / 16
    for down in (1, 2):
        r = Renderer(64, 36, params=RenderParams(light_dir=(0.0, 0.0, 1.0), floor=False,
                                                 dust_light_downsample=down), ctx=ctx)
        r.set_geometry(g, sp)
        r.render(*rest(g), dust=d)
        m = 16 // down
        tr = np.frombuffer(r._dust_tex["light"].read(), np.float32).reshape(m, m, m)  # [k, j, i]
        col = tr[:, m // 2, m // 2]
        assert np.all(np.diff(col) > 0)               # more light higher up (light from +z)
        # uniform density: optical depth from light cell k's centre to the top of the grid
        expect = np.exp(-1000 * 0.002 * h * (16 - down * (np.arange(m) + 0.5)))
        assert np.abs(col - expect).max() < 2e-3
        r.release_geometry()



def test_dust_detail_field_changes_the_image(flat, scene):
    g, _ = scene
    p, q = rest(g)
    d = dust_block((0.0, -0.3, 0.0), (0.4, -0.05, 0.4))
    plain = flat.render(p, q, dust=d)
    n = d.density.shape[0]
    ii = np.indices((n, n, n)).astype(np.float32)       # identity coordinates, in cells
    d.detail = ii
    with_detail = flat.render(p, q, dust=d)
    d.detail = ii + 3.7
    shifted = flat.render(p, q, dust=d)
    assert (np.abs(with_detail.astype(int) - plain).sum(2) > 3).sum() > 100
    assert (np.abs(shifted.astype(int) - with_detail).sum(2) > 3).sum() > 100


# ----------------------------------------------------------------------------- golden, determinism

def golden_scene(ctx, scene):
    g, sp = scene
    r = Renderer(160, 90, params=RenderParams(), ctx=ctx)
    r.set_geometry(g, sp)
    p, q = perturbed(g, seed=2)
    intact = np.ones(len(sp), bool)
    intact[::7] = False
    act = np.ones(g.n_elements, bool)
    act[[3, 17]] = False
    rng = np.random.default_rng(4)
    nd = 30
    deb = DebrisFrame(positions=rng.uniform([0.0, -0.2, 0.01], [0.4, 0.0, 0.1], (nd, 3)),
                      orientations=Rotation.random(nd, random_state=5).as_quat(),
                      sizes=rng.uniform(0.005, 0.02, nd), source_elements=rng.integers(0, g.n_elements, nd))
    dust = dust_block((0.0, -0.25, 0.0), (0.45, 0.1, 0.25), value=0.003)
    n = dust.density.shape[0]
    dust.detail = np.indices((n, n, n)).astype(np.float32) * 1.3
    img = r.render(p, q, active=act, debris=deb, dust=dust, springs_intact=intact)
    r.release_geometry()
    return img


def test_same_inputs_give_the_same_image(ctx, scene):
    a = golden_scene(ctx, scene)
    b = golden_scene(ctx, scene)
    assert np.array_equal(a, b)


def test_golden_image(ctx, scene):
    img = golden_scene(ctx, scene)
    path = GOLDEN / "wall_debris_dust_160x90.png"
    if os.environ.get("DSIM_REGEN_GOLDEN") == "1":
        write_png(path, img)
        assert path.stat().st_size < 100_000
    if not path.exists():
        pytest.fail(f"no golden image {path.name}: run with DSIM_REGEN_GOLDEN=1 to create it")
    ref = read_png(path)
    assert ref.shape == img.shape
    diff = np.abs(img.astype(int) - ref.astype(int)).max(axis=2)
    # tolerance for another GL implementation: small mean error, few strongly different pixels
    assert diff.mean() < 2.0, diff.mean()
    assert (diff > 24).mean() < 0.01, (diff > 24).mean()


def test_default_camera_frames_the_scene(ctx, scene):
    g, sp = scene
    r = Renderer(160, 90, params=RenderParams(background=BG, floor=False), ctx=ctx)
    r.set_geometry(g, sp)
    m = ~is_bg(r.render(*rest(g)))
    ys, xs = np.nonzero(m)
    assert m.sum() > 0.05 * m.size
    assert xs.min() > 0 and xs.max() < 159 and ys.min() > 0 and ys.max() < 89   # whole wall in view
    r.release_geometry()


def test_detail_zeroed_away_from_dust_leaves_the_image_unchanged(flat, scene):
    """The dust march reads the detail only where the trilinear density is > 0, so detail
    zeroed in cells more than one cell from any dust (DustSim.encode_detail with an
    encoding, as dust_node sends it) draws the same image bit for bit."""
    from destruction_sim.core.dust.sim import dilate26
    g, _ = scene
    p, q = rest(g)
    d = dust_block((0.0, -0.3, 0.0), (0.3, -0.05, 0.3))
    n = d.density.shape[0]
    d.detail = np.indices((n, n, n)).astype(np.float32) * 1.3 + 0.4
    full = flat.render(p, q, dust=d)
    near = dilate26(d.density > 0)
    assert 0 < near.mean() < 0.6
    d.detail = np.where(near[None], d.detail, 0.0).astype(np.float32)
    assert np.array_equal(flat.render(p, q, dust=d), full)


def test_detail_cutoff_changes_the_image_by_at_most_a_level(flat, scene):
    """dust_node's detail_cutoff (1e-3) drops the detail of dust fainter than 1e-3 x the
    densest cell: a plume in a wide halo of such dust draws within one level of 255 of the
    full-detail image."""
    from destruction_sim.core.dust.sim import dilate26
    g, _ = scene
    p, q = rest(g)
    d = dust_block((-0.05, -0.35, -0.05), (0.4, 0.0, 0.4), value=0.004 * 9e-4)
    d.density = np.maximum(d.density, dust_block((0.0, -0.3, 0.0), (0.3, -0.05, 0.3)).density)
    n = d.density.shape[0]
    d.detail = np.indices((n, n, n)).astype(np.float32) * 1.3 + 0.4
    full = flat.render(p, q, dust=d)
    near = dilate26(d.density > 1e-3 * d.density.max())
    assert (d.density > 0).sum() > 1.5 * near.sum()
    d.detail = np.where(near[None], d.detail, 0.0).astype(np.float32)
    diff = np.abs(flat.render(p, q, dust=d).astype(int) - full.astype(int))
    assert diff.max() <= 1
