"""core.coupling: fractures -> debris -> dust sources, the step the pipeline and debris_node share."""
import numpy as np
import pytest

from destruction_sim.core.cells import compute_cells
from destruction_sim.core.coupling import Fractures, couple_fractures, element_densities
from destruction_sim.core.debris import DebrisSim
from destruction_sim.core.dust.grid import Grid
from destruction_sim.core.dust.sim import DustSim



def box_mesh(lo, hi):
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])], float)
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


@pytest.fixture(scope="module")
def cells():
    rng = np.random.default_rng(11)
    v, t = box_mesh((0, 0, 0), (1, 1, 0.2))
    return compute_cells(rng.uniform((0.05, 0.05, 0.05), (0.95, 0.95, 0.15), (40, 3)), v, t)


def batch(cells, k, seed=3):
    rng = np.random.default_rng(seed)
    el = rng.choice(cells.n_elements, size=k, replace=False).astype(np.int64)
    q = rng.normal(size=(k, 4))
    return Fractures(el, cells.centres[el] + [0, 0, 0.5], rng.normal(size=(k, 3)), rng.uniform(0.01, 0.1, k),
                     np.exp(rng.uniform(np.log(1e-4), np.log(1e-2), k)), np.full(k, 1e-6), np.full(k, 0.6),
                     q / np.linalg.norm(q, axis=1)[:, None])


def dust_sim():
    return DustSim(Grid.fit_to_scene(np.zeros(3), np.array([1.0, 1.0, 0.2]), 16, margin=0.5, floor_z=0.0))


def test_element_densities_is_mass_over_sphere_volume():
    assert element_densities([4.0 / 3.0 * np.pi * 8.0], [2.0]) == pytest.approx([1.0], rel=1e-15)
    assert np.isfinite(element_densities([1.0], [0.0])).all()


def test_mass_goes_to_debris_and_dust_and_the_dust_into_the_grid(cells):
    f = batch(cells, 12)
    rho = element_densities(np.full(cells.n_elements, 0.05), np.full(cells.n_elements, 0.02))
    debris, dust = DebrisSim(), dust_sim()
    src = couple_fractures(debris, f, cells, rho, dust)
    assert src.count == 12 and debris.spawned_total > 0
    # every kilogram of the broken elements is debris or dust (Sect. 3.3)
    assert debris.mass_spawned + src.masses.sum() == pytest.approx(f.mass.sum(), rel=1e-12)
    # the dust sim got exactly these sources: the same as feeding them by hand
    by_hand = dust_sim()
    by_hand.add_sources(src.positions, src.velocities, src.masses)
    assert np.array_equal(dust.density, by_hand.density) and dust.density.sum() > 0
    # each piece's drag uses its element's density
    expect = DebrisSim()
    expect.spawn_from_fractures(f.element, f.position, f.velocity, f.mass, f.r_max, f.r_dust, f.gs_modulus,
                                cells=cells, orientations=f.orientation, density=rho[f.element])
    assert np.array_equal(expect.state.drag_linear, debris.state.drag_linear)


def test_an_empty_batch_changes_nothing(cells):
    f = batch(cells, 3)
    empty = Fractures(*(np.asarray(a)[:0] for a in f))
    debris, dust = DebrisSim(), dust_sim()
    src = couple_fractures(debris, empty, cells, np.ones(cells.n_elements), dust)
    assert src.count == 0 and debris.spawned_total == 0 and debris.state.n == 0
    assert not dust.density.any()
    # and the seeded spin axes of a later batch are those of a first batch (no draws consumed)
    fresh = DebrisSim()
    couple_fractures(debris, f, cells, np.ones(cells.n_elements))
    couple_fractures(fresh, f, cells, np.ones(cells.n_elements))
    assert np.array_equal(debris.state.angular_velocities, fresh.state.angular_velocities)
