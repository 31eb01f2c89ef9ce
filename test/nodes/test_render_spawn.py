"""render_node across a spawn: the geometry (latched topic) and the element states (another
topic) of the frames around it can arrive in either order. A frame with more elements than
the geometry waits for it; one with fewer (from before the spawn) is skipped and acked;
neither kills the node (the soak's 'cannot reshape array of size 384 into shape (129,3)')."""
import numpy as np
import pytest

pytestmark = [pytest.mark.ros]


def _geometry(sim):
    from destruction_sim.core.cells import merge_cell_geometries
    from destruction_sim.core.geometry import object_geometry
    from destruction_sim.nodes.edem_node import stamp_of
    from destruction_sim.nodes.edem_node import element_geometry_msg
    g = merge_cell_geometries([object_geometry(sim, k) for k in range(len(sim.objects))])
    return element_geometry_msg(g, sim.object_id, sim.element_radius, sim.element_mass, sim.initial_positions,
                                list(sim.object_names), [str(getattr(m, "name", m)) for m in sim.object_materials],
                                sim.springs, sim.state.rest_len, stamp_of(sim.sim_time))


def test_states_and_geometry_of_a_spawn_in_either_order(ros_domain):
    import rclpy
    from destruction_sim.core import packing, params
    from destruction_sim.core.edem.sim import EdemSim
    from destruction_sim.core.shapes import Box
    from destruction_sim.nodes.edem_node import stamp_of
    from destruction_sim.nodes.edem_node import states_msg
    from destruction_sim.nodes.render_node import RenderNode

    shape = Box([0, 0, 0.1], [0.08, 0.04, 0.08])
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor(0.0)
    sim.add_edem_object("wall", shape, packing.fill(shape, 40, 0.017, seed=2), params.make_material("concrete"))
    rclpy.init(domain_id=ros_domain)
    try:
        node = RenderNode()
        try:
            node._on_geometry(_geometry(sim))
            n0 = sim.state.n_elements
            parts = lambda k: {"states": states_msg(sim, k, stamp_of(k / 60)), "intact": node.drawer.intact}
            node._draw(1, parts(1))
            assert node.frames_drawn == 1
            old = parts(2)                                 # frame 2, from before the spawn
            sim.spawn_rigid_sphere([0.0, -0.3, 0.1], 0.05, density=7800.0)
            new3, new4 = parts(3), parts(4)                # after it: one element more
            node._draw(3, new3)                            # before the new geometry: held
            assert node.frames_drawn == 1 and 3 in node._held
            node._on_geometry(_geometry(sim))              # the geometry: frame 3 drawn now
            assert node.frames_drawn == 2 and not node._held
            assert node.drawer.n_elements == n0 + 1
            node._draw(2, old)                             # the old frame after it: skipped
            assert node.frames_skipped == 1 and node.frames_drawn == 2
            node._draw(4, new4)
            assert node.frames_drawn == 3
            assert node.report()["frames_skipped"] == 1
        finally:
            node.drawer.release()
            node.destroy_node()
    finally:
        rclpy.shutdown()
