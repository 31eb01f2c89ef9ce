"""A typo in a node's parameter name, in a params file or with -p, is refused with the
name, the closest declared names and exit status 2; it is never silently ignored."""
import textwrap

import pytest

from harness import ROOT, run_in_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns]
LIB = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"


@pytest.mark.parametrize("node,section,hint", [
    ("debris_node", "max_lve: 100", "'max_lve' (did you mean 'max_live'?)"),
    ("dust_node", "resolutoin: 32", "'resolutoin' (did you mean 'resolution'?)"),
    ("render_node", "widht: 320", "'widht' (did you mean 'width'?)"),
    ("edem_node", "lockstep_windw: 2", "lockstep_windw"),
])
def test_typo_in_params_file_is_named(node, section, hint, tmp_path, ros_domain):
    f = tmp_path / "p.yaml"
    base = (ROOT / "test" / "e2e" / "small_wall.yaml").read_text() if node == "edem_node" else ""
    f.write_text(base + textwrap.dedent(f"""
    {node}:
      ros__parameters:
        {section}
    """) if node != "edem_node" else base.replace("    seed: 3", f"    seed: 3\n    {section}"))
    r = run_in_netns(f'"{LIB / node}" --ros-args --params-file "{f}"', timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert hint in r.stderr, r.stderr


def test_typo_with_dash_p_is_named(ros_domain):
    r = run_in_netns(f'"{LIB / "debris_node"}" --ros-args -p speed_factr:=2.0', timeout=120)
    assert r.returncode == 2 and "'speed_factr'" in r.stderr, r.stdout + r.stderr


def test_every_edem_node_parameter_may_sit_in_its_scene_section():
    # edem_node's params-file section is the scene: the scene parser skips NODE_PARAMS, so a
    # parameter declared but missing there would be refused as an unknown scene key
    import re

    from destruction_sim.nodes.edem_node import NODE_PARAMS

    src = (ROOT / "destruction_sim" / "nodes" / "edem_node.py").read_text()
    declared = set(re.findall(r'(?:declare|_strings)\(self, "([a-z_0-9]+)"', src))
    assert len(declared) > 15
    assert declared <= set(NODE_PARAMS), sorted(declared - set(NODE_PARAMS))
