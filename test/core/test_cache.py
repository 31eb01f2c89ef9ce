"""The scene cache (core/cache.py): a second build of the same scene takes the packing and
the cells from disk, bit for bit what the first computed; changed code or inputs, a damaged
file, or the cache switched off all compute afresh."""
import numpy as np
import pytest

from destruction_sim.core import cache, packing, scene
from destruction_sim.core.geometry import scene_geometry

SCENE = """
edem_node:
  ros__parameters:
    objects: [wall]
    wall: {shape: box, size: [0.3, 0.08, 0.3], center: [0, 0, 0.15], elements: 96, element_radius: 0.017}
"""


def test_get_or_compute_stores_and_recovers(tmp_path, monkeypatch):
    monkeypatch.setenv("DSIM_CACHE_DIR", str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return {"a": np.arange(5.0)}

    k = cache.key("x", np.arange(3), {"p": 1.5})
    assert np.array_equal(cache.get_or_compute("t", k, compute)["a"], np.arange(5.0))
    assert np.array_equal(cache.get_or_compute("t", k, compute)["a"], np.arange(5.0)) and len(calls) == 1
    (tmp_path / f"t-{k}.pkl").write_bytes(b"not a pickle")              # damaged: recomputed, replaced
    cache.get_or_compute("t", k, compute)
    assert len(calls) == 2 and cache.get_or_compute("t", k, compute) and len(calls) == 2
    assert cache.key("x", np.arange(3), {"p": 1.5}) == k != cache.key("x", np.arange(3), {"p": 1.50001})
    assert cache.key(np.arange(3)) != cache.key(np.arange(3).astype(np.int32))   # dtype is part of the key
    monkeypatch.setenv("DSIM_CACHE_DIR", "off")
    cache.get_or_compute("t", k, compute)
    assert len(calls) == 3


def test_second_build_comes_from_the_cache_and_is_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("DSIM_CACHE_DIR", str(tmp_path / "c"))
    f = tmp_path / "s.yaml"
    f.write_text(SCENE)
    a = scene.build(scene.load_scene_file(f))
    ga = scene_geometry(a)
    kinds = sorted(p.name.split("-")[0] for p in (tmp_path / "c").iterdir())
    assert kinds == ["cells", "critical_dt", "packing"]

    def boom(*a, **k):
        raise AssertionError("computed again")
    monkeypatch.setattr(packing, "fill", boom)
    from destruction_sim.core import cells
    from destruction_sim.core.edem import critical_dt
    monkeypatch.setattr(cells, "compute_cells", boom)
    monkeypatch.setattr(critical_dt, "critical_dt", boom)
    b = scene.build(scene.load_scene_file(f))
    gb = scene_geometry(b)
    assert np.array_equal(a.state.pos, b.state.pos) and np.array_equal(a.springs, b.springs)
    assert np.array_equal(ga.vertex_positions, gb.vertex_positions) and np.array_equal(ga.face_normals, gb.face_normals)
    # another seed is another packing: computed (and here refused by the stub)
    f.write_text(SCENE.replace("objects: [wall]", "objects: [wall]\n    seed: 99"))
    with pytest.raises(AssertionError, match="computed again"):
        scene.build(scene.load_scene_file(f))


def test_unwritable_cache_only_costs_time(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.write_text("a file, not a directory")
    monkeypatch.setenv("DSIM_CACHE_DIR", str(ro))
    f = tmp_path / "s.yaml"
    f.write_text(SCENE)
    with pytest.warns(UserWarning, match="not writable"):
        sim = scene.build(scene.load_scene_file(f))
    assert sim.state.n_elements == 96
