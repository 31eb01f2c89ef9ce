"""The renderer's fast path against the full-detail path at the same resolution: back-face
culling, debris drawn as a fitted proxy when a few pixels across, dust marched at a reduced
resolution with an empty-space skip and a depth-aware upsample. Compared per pixel with the
golden images' tolerance; the difference images go to the test's tmp directory."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))

moderngl = pytest.importorskip("moderngl")

from destruction_sim.render.renderer import (DebrisFrame, DustFrame, Renderer, RenderParams,  # noqa: E402
                                              brick_occupancy)
from destruction_sim.render.video import write_png  # noqa: E402

# as test_golden: at most 1 % of the pixels off by more than 24 levels, mean difference < 1.5
TOL_FRACTION, TOL_LEVEL, TOL_MEAN = 0.01, 24, 1.5


from test_renderer import ctx, scene  # noqa: E402,F401  (the same GL context and wall fixtures)


def frame_inputs(g, sp, seed=2):
    """A broken, perturbed wall with debris in front of it (near and far) and a dust plume."""
    rng = np.random.default_rng(seed)
    p = g.centres + rng.normal(0.0, 0.002, g.centres.shape)
    q = Rotation.from_rotvec(rng.normal(0.0, 0.05, (g.n_elements, 3))).as_quat()
    intact = np.ones(len(sp), bool)
    intact[::6] = False
    nd = 120
    deb = DebrisFrame(positions=rng.uniform([-0.1, -0.6, 0.01], [0.5, 0.0, 0.3], (nd, 3)),
                      orientations=Rotation.random(nd, random_state=5).as_quat(),
                      sizes=rng.uniform(0.0015, 0.03, nd), source_elements=rng.integers(0, g.n_elements, nd))
    n, h, origin = 32, 0.8 / 32, np.array([-0.2, -0.5, 0.0])
    c = origin + (np.arange(n) + 0.5)[:, None] * h
    x, y, z = np.meshgrid(c[:, 0], c[:, 1], c[:, 2], indexing="ij")
    rho = 0.02 * np.exp(-(((x - 0.2) / 0.15) ** 2 + ((y + 0.05) / 0.15) ** 2 + ((z - 0.15) / 0.12) ** 2))
    rho[rho < 1e-5] = 0
    detail = np.indices((n, n, n)).astype(np.float32) + rng.normal(0, 0.3, (3, n, n, n)).astype(np.float32)
    dust = DustFrame(rho.astype(np.float32), origin=origin, cell_size=h, detail=detail)
    return dict(positions=p, orientations=q, springs_intact=intact, debris=deb, dust=dust)


def diff_stats(a, b, tmp_path, name):
    d = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2)
    write_png(tmp_path / f"{name}_diff_x8.png", np.clip(8 * d, 0, 255).astype(np.uint8))
    return float((d > TOL_LEVEL).mean()), float(d.mean()), d


def render_with(ctx, g, sp, params, w, h, inputs):
    r = Renderer(w, h, params=params, ctx=ctx)
    r.set_geometry(g, sp)
    img = r.render(**inputs)
    r.release_geometry()
    return img, r


def off_and_on(ctx, g, sp, inputs, flag, w=320, h=180, **kw):
    """The frame with RenderParams' ``flag`` off and on (the other parameters ``kw``):
    ([image off, image on], [renderer off, renderer on])."""
    out = [render_with(ctx, g, sp, RenderParams(**kw, **{flag: on}), w, h, inputs) for on in (False, True)]
    return [img for img, _ in out], [r for _, r in out]


@pytest.mark.parametrize("w,h", [(320, 180), (640, 360)])
def test_fast_path_matches_the_full_detail_path(ctx, scene, tmp_path, w, h):
    g, sp = scene
    inp = frame_inputs(g, sp)
    full, _ = render_with(ctx, g, sp, RenderParams.full_detail(), w, h, inp)
    fast, r = render_with(ctx, g, sp, RenderParams(), w, h, inp)
    write_png(tmp_path / "full.png", full)
    write_png(tmp_path / "fast.png", fast)
    frac, mean, _ = diff_stats(fast, full, tmp_path, "fast_vs_full")
    # the fast path did take its shortcuts here (else the comparison proves nothing)
    near, far = r.last_debris_lod
    assert far > 0 and near > 0
    assert RenderParams().dust_scale(w) >= 2
    assert frac <= TOL_FRACTION and mean < TOL_MEAN, f"{100 * frac:.2f} % > {TOL_LEVEL}, mean {mean:.2f} ({tmp_path})"
    # and the comparison can fail: the same frame without its dust is far off
    nodust, _ = render_with(ctx, g, sp, RenderParams(), w, h, inp | {"dust": None})
    assert diff_stats(nodust, full, tmp_path, "nodust")[0] > TOL_FRACTION


def test_back_face_culling_changes_no_visible_pixel_of_note(ctx, scene, tmp_path):
    g, sp = scene
    inp = frame_inputs(g, sp, seed=3) | {"dust": None}
    a, _ = render_with(ctx, g, sp, RenderParams(cull_back_faces=True, debris_lod_px=0.0), 320, 180, inp)
    b, _ = render_with(ctx, g, sp, RenderParams(cull_back_faces=False, debris_lod_px=0.0), 320, 180, inp)
    _, _, d = diff_stats(a, b, tmp_path, "cull")
    assert (d > 0).mean() < 1e-3        # a few edge-on pixels where coincident copies z-fight


def test_debris_proxy_covers_its_cell(ctx, scene):
    g, sp = scene
    bg = (1.0, 0.0, 1.0)
    off = np.zeros(g.n_elements, bool)
    p0, q0 = g.centres, np.tile([0.0, 0.0, 0.0, 1.0], (g.n_elements, 1))
    areas = {}
    for lod in (0.0, 1e9):              # always the mesh / always the proxy
        r = Renderer(320, 180, params=RenderParams(background=bg, floor=False, debris_lod_px=lod), ctx=ctx)
        r.set_geometry(g, sp, radii=np.full(g.n_elements, 0.02))
        d = DebrisFrame(positions=[[0.2, -0.1, 0.2]], orientations=[[0.1, 0.2, 0.3, 0.93]], sizes=[0.04],
                        source_elements=[10])
        img = r.render(p0, q0, active=off, debris=d)
        areas[lod] = ~np.all(img == (255, 0, 255), axis=2)
        assert r.last_debris_lod == ((1, 0) if lod == 0 else (0, 1))
        r.release_geometry()
    mesh, proxy = areas[0.0], areas[1e9]
    assert mesh.sum() > 100
    assert (mesh ^ proxy).sum() < 0.25 * mesh.sum()        # a 20-triangle fit of a ~14-face cell


def test_debris_size_on_screen_picks_the_level(ctx, scene):
    g, sp = scene
    r = Renderer(320, 180, params=RenderParams(debris_lod_px=4.0), ctx=ctx)
    r.set_geometry(g, sp)
    eye = np.asarray(r.camera.eye, float)
    fwd = np.asarray(r.camera.target, float) - eye
    fwd /= np.linalg.norm(fwd)
    px = r.debris_pixels([eye + fwd * 1.0, eye + fwd * 2.0, eye - fwd], [0.01, 0.01, 0.01])
    f_px = 180 / (2 * np.tan(np.radians(r.camera.fov_y_deg) / 2))
    assert np.allclose(px[:2], [0.01 * f_px, 0.005 * f_px]) and np.isinf(px[2])
    r.release_geometry()


def test_brick_occupancy_is_the_brute_force_one():
    rng = np.random.default_rng(0)
    occ = rng.random((13, 9, 17)) > 0.995
    for brick in (2, 4):
        got = brick_occupancy(occ, brick)
        nb = [-(-n // brick) for n in occ.shape]
        assert got.shape == tuple(nb)
        for b in np.ndindex(*nb):
            lo = [max((bi - 1) * brick, 0) for bi in b]
            hi = [(bi + 2) * brick for bi in b]
            want = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].any()
            assert got[b] == want, (brick, b)


def test_empty_space_skip_gives_the_same_image(ctx, scene, tmp_path):
    g, sp = scene
    inp = frame_inputs(g, sp) | {"debris": None}
    # two separate blobs: the rays cross empty bricks between them
    rho = np.zeros((32, 32, 32), np.float32)
    rho[4:9, 10:16, 3:9] = 0.004
    rho[22:28, 10:16, 3:9] = 0.003
    inp["dust"] = DustFrame(rho, origin=np.array([-0.2, -0.5, 0.0]), cell_size=0.8 / 32)
    imgs = [render_with(ctx, g, sp, RenderParams(dust_resolution_scale=1, dust_skip_empty=s), 320, 180, inp)[0]
            for s in (False, True)]
    _, _, d = diff_stats(imgs[1], imgs[0], tmp_path, "skip")
    assert d.max() <= 1                 # the same samples (float rounding of t aside)
    assert (np.abs(imgs[0].astype(int) - render_with(ctx, g, sp, RenderParams(), 320, 180,
                                                     inp | {"dust": None})[0]).max(axis=2) > 3).sum() > 100


def _small_plume(inp):
    """A plume in one corner of the 32^3 grid: most of the screen sees no dust."""
    rho = np.zeros((32, 32, 32), np.float32)
    rho[3:9, 12:18, 2:8] = 0.01
    rho[5:7, 14:16, 4:6] = 0.03
    return inp | {"dust": DustFrame(rho, origin=np.array([-0.2, -0.5, 0.0]), cell_size=0.8 / 32)}


@pytest.mark.parametrize("scale", [1, 4])
def test_dust_scissor_gives_the_same_image(ctx, scene, tmp_path, scale):
    g, sp = scene
    inp = _small_plume(frame_inputs(g, sp) | {"debris": None})
    imgs, rs = off_and_on(ctx, g, sp, inp, "dust_scissor", dust_resolution_scale=scale)
    rays = [r.last_dust_rays for r in rs]
    assert np.array_equal(imgs[0], imgs[1])
    w, h = -(-320 // scale), -(-180 // scale)
    assert rays[0] == w * h and 0 < rays[1] < 0.5 * rays[0]     # the plume's rectangle only
    no_dust, _ = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"dust": None})
    assert (np.abs(imgs[1].astype(int) - no_dust).max(axis=2) > 3).sum() > 50   # there is dust to see


def test_box_pixels():
    from destruction_sim.render.camera import Camera
    cam = Camera(np.array([0.0, -3.0, 0.5]), np.array([0.0, 0.0, 0.5]))
    vp = cam.view_projection(2.0)
    x, y, w, h = Renderer.box_pixels(vp, (-0.1, -0.1, 0.4), (0.1, 0.1, 0.6), 200, 100)
    pts = cam.project(np.array([[sx, sy, sz] for sx in (-0.1, 0.1) for sy in (-0.1, 0.1) for sz in (0.4, 0.6)]),
                      200, 100)
    px, py = pts[:, 0], 100 - pts[:, 1]                         # GL rows count from the bottom
    assert x <= px.min() and px.max() <= x + w and y <= py.min() and py.max() <= y + h
    assert w < 40 and h < 40                                    # a small box stays small
    assert Renderer.box_pixels(vp, (-0.1, -5.0, 0.4), (0.1, -4.0, 0.6), 200, 100) == (0, 0, 200, 100)  # behind
    assert Renderer.box_pixels(vp, (5.0, -0.1, 0.4), (5.2, 0.1, 0.6), 200, 100) is None               # off screen


def test_cached_floor_is_the_shaded_floor_and_follows_the_camera(ctx, scene):
    from destruction_sim.render.camera import Camera
    g, sp = scene
    inp = frame_inputs(g, sp) | {"dust": None}
    r = {on: Renderer(320, 180, params=RenderParams(floor_cache=on, floor_blit=False), ctx=ctx) for on in (False, True)}
    for rr in r.values():
        rr.set_geometry(g, sp)
    for eye in ((0.3, -2.0, 0.9), (1.5, -1.5, 0.4)):           # the second view must redraw the cache
        for rr in r.values():
            rr.camera = Camera(np.array(eye), np.array([0.3, 0.0, 0.2]))
        a, b = r[False].render(**inp), r[True].render(**inp)
        assert np.array_equal(a, b), eye
    for rr in r.values():
        rr.release_geometry()


def test_half_float_detail_draws_as_float32(ctx, scene):
    """Detail given as float16 (as DustGrid carries it) is uploaded as a half-float texture: the
    image is the one of the same values in float32."""
    g, sp = scene
    inp = frame_inputs(g, sp) | {"debris": None}
    d = inp["dust"]
    half = d.detail.astype(np.float16)
    imgs = []
    for det in (half, half.astype(np.float32)):
        frame = DustFrame(d.density, origin=d.origin, cell_size=d.cell_size, detail=det)
        img, r = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"dust": frame})
        imgs.append(img)
        assert r._dust_tex["detail0"].dtype == ("f2" if det.dtype == np.float16 else "f4")
    assert np.array_equal(imgs[0], imgs[1])


def test_light_skip_changes_no_texel_the_march_reads(ctx, scene):
    """Light cells in empty bricks are not marched; every texel a dusty sample can read (within
    1 + downsample density cells of dust) is the full march's."""
    g, sp = scene
    inp = _small_plume(frame_inputs(g, sp) | {"debris": None})
    light = []
    for r in off_and_on(ctx, g, sp, inp, "dust_skip_empty", dust_light_clip=False)[1]:
        lt = r._dust_tex["light"]
        light.append(np.frombuffer(lt.read(), np.float32).reshape(lt.size[::-1]).copy())
    rho = inp["dust"].density_xfast() > 0                       # (z, y, x)
    down = RenderParams().dust_light_downsample
    from scipy.ndimage import binary_dilation
    near = binary_dilation(rho, np.ones((3 + 2 * down,) * 3, bool))   # within 1 + down cells
    read = near.reshape(16, 2, 16, 2, 16, 2).any(axis=(1, 3, 5))
    assert read.sum() > 0 and np.array_equal(light[0][read], light[1][read])
    assert (light[0][~read] != light[1][~read]).any()            # the skip did skip something


def test_depth_aware_upsample_beats_nearest_at_silhouettes(ctx, scene, tmp_path):
    g, sp = scene
    inp = frame_inputs(g, sp) | {"debris": None}
    full, _ = render_with(ctx, g, sp, RenderParams.full_detail(), 320, 180, inp)
    err = {}
    for mode in ("nearest", "depth"):
        img, _ = render_with(ctx, g, sp, RenderParams(dust_resolution_scale=4, dust_upsample=mode), 320, 180, inp)
        err[mode] = diff_stats(img, full, tmp_path, f"up_{mode}")[1]
    assert err["depth"] < err["nearest"], err


def test_bad_dust_scale_is_refused():
    with pytest.raises(ValueError, match="dust_resolution_scale"):
        RenderParams(dust_resolution_scale=3).dust_scale(640)


def cache_positions(r):
    return np.frombuffer(r._vcache.buffer.read(), np.float32).reshape(-1, 4).copy()


@pytest.mark.parametrize("seed", range(4))
def test_dirty_runs_are_the_runs_of_dirty_vertices(seed):
    """The compiled run finder of the vertex cache against the numpy reference (dirty_vertices +
    runs): random slots (some empty), moved flags of every density, pending vertices; -1 past the
    capacity."""
    from destruction_sim.render.eq8_cpu import dirty_runs
    from destruction_sim.render.vertex_cache import dirty_vertices, runs
    rng = np.random.default_rng(seed)
    n, nv = 300, 2000
    ve = rng.integers(0, n, (nv, 4)).astype(np.uint32)
    ve[rng.random((nv, 4)) < 0.3] = 0xFFFFFFFF
    ve = np.sort(ve, axis=1)
    for frac in (0.0, 0.002, 0.02, 0.3, 1.0):
        moved = rng.random(n) < frac
        pending = rng.choice(nv, 5, replace=False) if frac < 0.5 else np.zeros(0, np.int64)
        pend = np.zeros(nv, bool)
        pend[pending] = True
        want = runs(dirty_vertices(moved, ve, pending))
        starts, counts = np.empty(nv, np.int64), np.empty(nv, np.int64)
        k = dirty_runs(moved, ve, pend, starts, counts)
        assert list(zip(starts[:k].tolist(), counts[:k].tolist())) == want
        if len(want) > 1:
            assert dirty_runs(moved, ve, pend, starts[:len(want) - 1], counts[:len(want) - 1]) == -1


def test_vertex_cache_redoes_exactly_the_vertices_of_moved_elements(ctx, scene):
    from scipy.spatial import cKDTree
    g, sp = scene
    r = Renderer(320, 180, params=RenderParams(vertex_tolerance_px=0.25), ctx=ctx)
    r.set_geometry(g, sp)
    p0, q0 = frame_inputs(g, sp)["positions"], frame_inputs(g, sp)["orientations"]
    r.render(p0, q0)
    assert r.last_vertices_transformed == r._nv                      # first frame: all
    assert np.array_equal(cache_positions(r), r.eq8_vertex_positions(p0, q0))
    r.render(p0, q0)
    assert r.last_vertices_transformed == 0                          # nothing moved: nothing redone
    # one element moves by ~3 px, another by a hundredth of a pixel
    p1 = p0.copy()
    px_m = 1.0 / r.debris_pixels([p0[5]], [1.0])[0]                  # metres per pixel at its depth
    p1[5, 0] += 3 * px_m
    p1[9, 2] += 0.01 * px_m
    before = cache_positions(r)
    r.render(p1, q0)
    after = cache_positions(r)
    exact = r.eq8_vertex_positions(p1, q0)
    ve = r.vertex_slots[0]
    touches5 = np.any(ve == 5, axis=1)
    assert r.last_vertices_transformed == touches5.sum() > 0
    assert np.array_equal(after[touches5], exact[touches5])          # redone: the exact eq. (8)
    assert np.array_equal(after[~touches5], before[~touches5])       # kept (element 9 moved too little)
    # copies of shared vertices still coincide bit for bit
    wv = g.world_vertices()
    pairs = cKDTree(wv).query_pairs(1e-9, output_type="ndarray")
    assert np.array_equal(after[pairs[:, 0], :3], after[pairs[:, 1], :3])
    # a broken spring redoes the vertices of its faces even though nothing moved
    intact = np.ones(len(sp), bool)
    s = int(np.unique(g.face_springs[g.face_springs >= 0])[3])
    intact[s] = False
    r.render(p1, q0, springs_intact=intact)
    assert r.last_vertices_transformed == len(r.vertices_of_spring(s))
    assert np.array_equal(cache_positions(r)[r.vertices_of_spring(s)], r.eq8_vertex_positions(p1, q0)[r.vertices_of_spring(s)])
    r.release_geometry()


def test_cached_vertices_draw_what_eq8_in_the_shader_draws(ctx, scene, tmp_path):
    g, sp = scene
    inp = frame_inputs(g, sp, seed=4) | {"dust": None, "debris": None}
    a, _ = render_with(ctx, g, sp, RenderParams(cache_vertices=True), 320, 180, inp)
    b, _ = render_with(ctx, g, sp, RenderParams(cache_vertices=False), 320, 180, inp)
    assert np.array_equal(a, b)


def test_light_clip_gives_the_same_image_over_fewer_cells(ctx, scene):
    """The light march over the cells near the occupied box only, stopped past it: the same
    pixels as the march of every cell to the grid's edge."""
    g, sp = scene
    inp = _small_plume(frame_inputs(g, sp) | {"debris": None})
    imgs, rs = off_and_on(ctx, g, sp, inp, "dust_light_clip", dust_resolution_scale=1)
    cells = []
    for r in rs:
        first, end = r._light_cells(r._dust_tex["light"].size, r.params.dust_light_downsample)
        cells.append(np.prod(np.subtract(end, first)))
    assert np.array_equal(imgs[0], imgs[1])
    assert cells[0] == 16 ** 3 and 0 < cells[1] < cells[0] / 8
    no_dust, _ = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"dust": None})
    assert (np.abs(imgs[1].astype(int) - no_dust).max(axis=2) > 3).sum() > 50   # there is dust to see


@pytest.mark.parametrize("cache", [False, True])
def test_split_interior_draws_what_the_kind_lookup_draws(ctx, scene, tmp_path, cache):
    """Interior triangles as a second draw tinted by a uniform: the image of the per-fragment
    lookup of each triangle's kind (a rounding step of the tint aside)."""
    g, sp = scene
    inp = frame_inputs(g, sp) | {"dust": None}
    imgs, (_, r) = off_and_on(ctx, g, sp, inp, "split_interior", cache_vertices=cache)
    assert 0 < r.n_exterior_triangles < r.n_drawn_triangles            # both runs drawn
    _, _, d = diff_stats(imgs[1], imgs[0], tmp_path, "split")
    assert d.max() <= 1
    untinted, _ = render_with(ctx, g, sp, RenderParams(interior_tint=1.0), 320, 180, inp)
    assert (np.abs(imgs[1].astype(int) - untinted).max(axis=2) > 3).sum() > 20   # the tint shows


def test_flush_between_runs_draws_the_same_image(ctx, scene):
    """A glFlush after the cells' exterior run and the near debris hands the same commands to the
    driver earlier: the same pixels, cells, debris and floor, as without it."""
    from destruction_sim.render import renderer

    g, sp = scene
    inp = frame_inputs(g, sp) | {"dust": None}
    imgs, (_, r) = off_and_on(ctx, g, sp, inp, "flush_runs", cache_vertices=True)
    assert 0 < r.n_exterior_triangles < r.n_drawn_triangles            # a flush between two runs
    assert renderer._GL_FLUSH and renderer._GL_FLUSH[0] is not None    # the flush was found and called
    assert np.array_equal(imgs[0], imgs[1])
    no_debris, _ = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"debris": None})
    assert (np.abs(imgs[1].astype(int) - no_debris).max(axis=2) > 3).sum() > 20   # the debris shows


@pytest.mark.parametrize("scale", [2, 4])
def test_gather_upsample_draws_what_the_texel_fetch_upsample_draws(ctx, scene, scale):
    """The depth-aware upsample reading its 4 dust pixels and depths by textureGather, and writing
    a dust-free block as (0, 0, 0, 1) instead of discarding it: the same pixels, silhouettes and
    depth edges included."""
    g, sp = scene
    inp = frame_inputs(g, sp) | {"debris": None}
    imgs, _ = off_and_on(ctx, g, sp, inp, "dust_gather", dust_resolution_scale=scale)
    assert np.array_equal(imgs[0], imgs[1])
    no_dust, _ = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"dust": None})
    assert (np.abs(imgs[1].astype(int) - no_dust).max(axis=2) > 3).sum() > 500   # there is dust to see


def test_floor_blit_is_the_floor_drawn_last_but_at_depth_ties(ctx, scene, tmp_path):
    """Each frame starting as a copy of the cached floor frame (colour and depth) draws the floor
    first, where the default draws it last: a cell fragment at exactly the floor's depth (the
    wall's foot on the floor) then shows the floor. Nothing else may differ."""
    g, sp = scene
    inp = frame_inputs(g, sp)
    imgs, _ = off_and_on(ctx, g, sp, inp, "floor_blit")
    _, _, d = diff_stats(imgs[1], imgs[0], tmp_path, "floor_blit")
    assert (d > 0).sum() <= 8, (d > 0).sum()
    no_floor, _ = render_with(ctx, g, sp, RenderParams(floor=False), 320, 180, inp)
    assert (np.abs(imgs[1].astype(int) - no_floor).max(axis=2) > 3).sum() > 5000   # the floor is there
    # and it follows the camera: a second view redraws the cached frame
    from destruction_sim.render.camera import Camera
    r = {on: Renderer(320, 180, params=RenderParams(floor_blit=on), ctx=ctx) for on in (False, True)}
    for rr in r.values():
        rr.set_geometry(g, sp)
    for eye in ((0.3, -2.0, 0.9), (1.5, -1.5, 0.4)):
        for rr in r.values():
            rr.camera = Camera(np.array(eye), np.array([0.3, 0.0, 0.2]))
        a, b = r[False].render(**inp), r[True].render(**inp)
        assert (np.abs(a.astype(int) - b).max(axis=2) > 0).sum() <= 8, eye
    for rr in r.values():
        rr.release_geometry()


def test_half_float_density_draws_as_float32(ctx, scene):
    """Density given as float16 (DustGrid's float16 encoding, which render_node no longer widens)
    is uploaded as a half-float texture: the image is the one of the same values in float32."""
    g, sp = scene
    inp = frame_inputs(g, sp) | {"debris": None}
    d = inp["dust"]
    half = d.density.astype(np.float16)
    assert (half > 0).sum() > 1000
    imgs = []
    for rho in (half, half.astype(np.float32)):
        frame = DustFrame(rho, origin=d.origin, cell_size=d.cell_size, detail=d.detail.astype(np.float16))
        img, r = render_with(ctx, g, sp, RenderParams(), 320, 180, inp | {"dust": frame})
        imgs.append(img)
        assert r._dust_tex["density"].dtype == ("f2" if rho.dtype == np.float16 else "f4")
    assert np.array_equal(imgs[0], imgs[1])


def test_positive_halves_by_their_bits():
    from destruction_sim.render.renderer import _positive
    a = np.array([0.0, -0.0, 6e-8, -6e-8, 1.0, -1.0, 65504.0, np.inf, -np.inf, np.nan], np.float16)
    assert _positive(a).tolist() == (a > 0).tolist()
    allbits = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16)
    with np.errstate(invalid="ignore"):
        assert np.array_equal(_positive(allbits), allbits > 0)


def test_occupied_ranges_are_the_brute_force_ones():
    from destruction_sim.render.renderer import occupied_ranges
    rng = np.random.default_rng(3)
    for _ in range(200):
        occ = rng.random(tuple(rng.integers(1, 10, 3))) > rng.choice([0.5, 0.97])
        if not occ.any():
            continue
        idx = np.argwhere(occ)           # (z, y, x)
        want = [(max(int(idx[:, a].min()) - 1, 0), min(int(idx[:, a].max()) + 2, occ.shape[a])) for a in (2, 1, 0)]
        assert occupied_ranges(occ) == want


def test_detail_uploaded_over_the_occupied_box_draws_the_same_frames(ctx, scene):
    """Only the occupied box of the detail layers goes up; the texels left from earlier frames
    beyond it are never read: frame by frame, while the plume moves and shrinks, the images of
    the whole upload."""
    g, sp = scene
    base = frame_inputs(g, sp) | {"debris": None}
    d = base["dust"]
    r = {on: Renderer(320, 180, params=RenderParams(dust_detail_box=on), ctx=ctx) for on in (False, True)}
    for rr in r.values():
        rr.set_geometry(g, sp)
    rng = np.random.default_rng(4)
    n = d.density.shape[0]
    for k, (lo, size) in enumerate(((2, 20), (10, 8), (4, 4), (20, 10))):
        rho = np.zeros_like(d.density)
        rho[lo:lo + size, 8:8 + size, 2:2 + size] = 0.004 * (1 + rng.random((size, size, size)))
        det = (np.indices((n, n, n)) + 0.5 * k + rng.normal(0, 0.3, (3, n, n, n))).astype(np.float16)
        frame = DustFrame(rho, origin=d.origin, cell_size=d.cell_size, detail=det)
        a, b = (r[on].render(**(base | {"dust": frame})) for on in (False, True))
        assert np.array_equal(a, b), k
        no_dust = r[False].render(**(base | {"dust": None}))
        assert (np.abs(a.astype(int) - no_dust).max(axis=2) > 3).sum() > 20, k     # the plume shows
    for rr in r.values():
        rr.release_geometry()
