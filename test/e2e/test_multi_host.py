"""Multi-host mode: debris_node runs in another network namespace (its own address,
joined by a veth pair that dsim makes), discovery crosses it, the lockstep holds.

The whole test runs inside `unshare -n -m` with a tmpfs on /run, so the namespaces and
the veth pair are private to it and no packet can reach any other address.
"""
import json
import os
import subprocess

import pytest

from harness import ROOT

pytestmark = [pytest.mark.ros, pytest.mark.netns]


def test_run_with_debris_node_on_a_second_host(ros_domain, tmp_path):
    exe = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
    scene = ROOT / "test" / "e2e" / "small_wall.yaml"
    out = tmp_path / "run"
    script = (f'mount -t tmpfs tmpfs /run && ip link set lo up && '
              f'"{exe}" run "{scene}" --frames 8 --no-render --out "{out}" --multi-host debris_node')
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    res = subprocess.run(["unshare", "--net", "--mount", "--", "bash", "-c", script], env=env,
                         capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "multi-host mode" in res.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 8 and s["failure"] is None
    # the remote node processed every frame and its output crossed back to this host
    assert s["published"]["debris_node"]["/debris/states"] == 9
    assert s["messages_recorded"]["/debris/states"] == 9
    assert s["published"]["dust_node"]["/dust/grid"] == 9
    cmds = json.loads((out / "launch.json").read_text())
    assert cmds["debris_node"][:3] == ["ip", "netns", "exec"]          # really on the other host
    assert cmds["edem_node"][0] != "ip"
    log = (out / "logs" / "debris_node.log").read_text()
    assert "geometry:" in log           # it got the latched geometry across the veth pair
