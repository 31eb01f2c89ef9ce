"""Faces sealed within a pixel tolerance (render/sealing.py): the numba kernel against its numpy
reference, the exact weight rule contained in it, and the image unchanged where it culls more."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

moderngl = pytest.importorskip("moderngl")

from destruction_sim.render.renderer import Renderer, RenderParams, sealed_faces  # noqa: E402
from destruction_sim.render.sealing import sealed_within, sealed_within_reference  # noqa: E402

from test_renderer import BG, H, W, ctx, front_camera, rest, scene  # noqa: E402,F401  (shared GL context, wall)


def renderer(ctx, g, sp, tol):
    r = Renderer(W, H, camera=front_camera(g), params=RenderParams(background=BG, floor=False, seal_tolerance_px=tol),
                 ctx=ctx)
    r.set_geometry(g, sp)
    return r


def split_wall(g, sp, r, shift_px):
    """The wall at rest with the springs across the plane x = median cut, the cells on one side
    moved by ``shift_px`` pixels along x (returns positions, orientations, intact, moved)."""
    p, q = rest(g)
    moved = g.centres[:, 0] < np.median(g.centres[:, 0])
    intact = moved[sp[:, 0]] == moved[sp[:, 1]]
    px_m = 1.0 / r.debris_pixels([p[0]], [1.0])[0]          # metres per pixel at the wall's depth
    p[moved, 0] -= shift_px * px_m
    return p, q, intact, moved


def kernel_inputs(r, tol):
    cam = r.camera
    eye = np.asarray(cam.eye, float)
    fwd = np.asarray(cam.target, float) - eye
    f_px = r.height / (2.0 * np.tan(np.radians(cam.fov_y_deg) / 2.0))
    return r._vcache.cpu, (eye, fwd / np.linalg.norm(fwd), float(f_px), float(tol)), r._face_table


@pytest.mark.parametrize("shift_px", [0.0, 0.1, 3.0])
def test_kernel_equals_the_numpy_reference(ctx, scene, shift_px):
    g, sp = scene
    r = renderer(ctx, g, sp, 0.25)
    p, q, intact, _ = split_wall(g, sp, r, shift_px)
    act = np.ones(g.n_elements, bool)
    act[7] = False                                          # a fractured element: its neighbours' faces show
    r.render(p, q, active=act, springs_intact=intact)
    x, _, faces = kernel_inputs(r, 0.0)
    for tol in (0.0, 0.05, 0.25, 5.0):
        _, view, _ = kernel_inputs(r, tol)
        fast = sealed_within(x, r._cluster, r._n_clusters, r._vertex_elements, act, view, faces)
        ref = sealed_within_reference(x, r._cluster, r._vertex_elements, act, view, faces)
        assert np.array_equal(fast, ref), (shift_px, tol)
        assert fast.any() and not fast.all()
    r.release_geometry()


def test_the_exact_rule_is_contained_and_the_tolerance_culls_more(ctx, scene):
    g, sp = scene
    r = renderer(ctx, g, sp, 0.25)
    p, q, intact, _ = split_wall(g, sp, r, 0.0)             # broken, not yet moved apart
    act = np.ones(g.n_elements, bool)
    r.render(p, q, springs_intact=intact)
    exact = sealed_faces(r._weights, r._vertex_elements, act, r._cluster, r._face_vertex_indices, r._face_starts,
                         r._face_nonempty, r._face_owner, r._face_neighbor)
    x, view0, faces = kernel_inputs(r, 0.0)
    at0 = sealed_within(x, r._cluster, r._n_clusters, r._vertex_elements, act, view0, faces)
    assert not (exact & ~at0).any()                         # copies equal bit for bit: sealed by both
    _, view, _ = kernel_inputs(r, 0.25)
    within = sealed_within(x, r._cluster, r._n_clusters, r._vertex_elements, act, view, faces)
    assert within.sum() > exact.sum()                       # the broken plane's faces, still closed
    r.release_geometry()


@pytest.mark.parametrize("shift_px", [0.0, 0.1, 3.0])
def test_the_image_is_the_exact_rules(ctx, scene, shift_px):
    """Culling by tolerance leaves the picture: at rest with a broken plane and a sub-pixel
    opening it draws fewer triangles for the same image; once the crack opens by 3 px its faces
    are drawn again (an open crack shows them: culling them would change the picture)."""
    g, sp = scene
    imgs, drawn = {}, {}
    for tol in (0.0, 0.25):
        r = renderer(ctx, g, sp, tol)
        p, q, intact, moved = split_wall(g, sp, r, shift_px)
        imgs[tol] = r.render(p, q, springs_intact=intact)
        drawn[tol] = r.n_drawn_triangles
        r.release_geometry()
    d = np.abs(imgs[0.0].astype(np.int16) - imgs[0.25].astype(np.int16)).max(axis=2)
    assert (d > 24).mean() <= 0.001, f"{(d > 24).sum()} pixels differ"
    if shift_px < 0.25:
        assert drawn[0.25] < drawn[0.0]
    else:
        assert drawn[0.25] == drawn[0.0]
    if shift_px == 3.0:   # and the comparison can fail: a tolerance wider than the opening hides its faces
        r = renderer(ctx, g, sp, 50.0)
        p, q, intact, _ = split_wall(g, sp, r, shift_px)
        wide = r.render(p, q, springs_intact=intact)
        r.release_geometry()
        dw = np.abs(imgs[0.0].astype(np.int16) - wide.astype(np.int16)).max(axis=2)
        assert (dw > 24).mean() > 0.001


def test_a_frame_with_nothing_redone_keeps_the_faces_and_the_next_one_updates_them(ctx, scene):
    """The sealing is skipped when no vertex was redone (and flags and view are the same); the
    crack's faces come back in the first frame in which it opens."""
    g, sp = scene
    r = renderer(ctx, g, sp, 0.25)
    p, q, intact, _ = split_wall(g, sp, r, 0.0)
    r.render(p, q, springs_intact=intact)
    closed = r.n_drawn_triangles
    r.render(p, q, springs_intact=intact)
    assert r.last_vertices_transformed == 0 and r.n_drawn_triangles == closed
    p3, q3, _, _ = split_wall(g, sp, r, 3.0)
    r.render(p3, q3, springs_intact=intact)
    opened = r.n_drawn_triangles
    r.release_geometry()
    exact = renderer(ctx, g, sp, 0.0)
    exact.render(p3, q3, springs_intact=intact)
    assert opened == exact.n_drawn_triangles > closed
    exact.release_geometry()
