"""A node killed mid-run (kill -9) stops `dsim run` with a message naming it and how it
died; the bag up to the fault is finalized and readable."""
import json
import os
import subprocess
import time

import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
SMALL = ROOT / "test" / "e2e" / "small_wall.yaml"   # quick to build: these tests are about processes


def test_killed_debris_node_is_named_and_the_bag_survives(ros_domain, tmp_path):
    from destruction_sim.bag.reader import BagReader
    out = tmp_path / "run"
    exe = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    p = subprocess.Popen(netns_cmd([str(exe), "run", str(SMALL), "--frames", "400", "--no-render",
                                    "--out", str(out)]), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    t0 = time.monotonic()
    seen = []
    for line in p.stdout:
        seen.append(line)
        if line.strip().startswith("frame ") and int(line.split()[1].split("/")[0]) >= 3:
            break
        assert time.monotonic() - t0 < 300, "".join(seen)
    killed = subprocess.run(["pkill", "-KILL", "-f", f"__node:=debris_node.*{out}"], capture_output=True)
    assert killed.returncode == 0, "no debris_node process to kill"
    rest, err = p.communicate(timeout=120)
    assert p.returncode == 1, "".join(seen) + rest + err
    assert "node debris_node died (killed by signal SIGKILL)" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["failure"] == "node debris_node died (killed by signal SIGKILL)"
    assert s["bag_finalized"] is True
    info = BagReader(out / "bag").info()
    assert info.finalized and info.counts()["/edem/element_states"] >= 4
    assert s["messages_recorded"]["/edem/element_states"] == info.counts()["/edem/element_states"]


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_interrupted_run_stops_every_node_cleanly_and_finalizes_the_bag(ros_domain, tmp_path, sig):
    import signal
    from destruction_sim.bag.reader import BagReader
    out = tmp_path / "run"
    exe = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    p = subprocess.Popen(netns_cmd([str(exe), "run", str(SMALL), "--frames", "400", "--no-render",
                                    "--out", str(out)]), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    seen = []
    for line in p.stdout:
        seen.append(line)
        if line.strip().startswith("frame ") and int(line.split()[1].split("/")[0]) >= 2:
            break
    p.send_signal(getattr(signal, sig))
    rest, err = p.communicate(timeout=120)
    assert p.returncode == 130, "".join(seen) + rest + err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted_by"] == sig and s["failure"] is None
    assert all(v == "exit status 0" for v in s["exit"].values()), s["exit"]
    assert s["bag_finalized"] is True
    assert (out / "bag" / "metadata.yaml").is_file() and BagReader(out / "bag").info().finalized
