"""`dsim run --restart`: a debris, dust or render node killed with kill -9 mid-run comes
back, re-reads the latched data and resumes; the run finishes and summary.json names the
restart and the frames the node missed. A restarted renderer draws the same images as a
run without the fault (it gets the springs broken before it rejoined)."""
import json
import os
import subprocess
import time

import numpy as np
import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
SCENE = ROOT / "test" / "e2e" / "small_wall_ball.yaml"   # 128 elements hit by a ball: breaks, fractures
FRAMES = 90
EXE = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"


def _run(out, domain, kill=None, kill_at=20):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    p = subprocess.Popen(netns_cmd([str(EXE), "run", str(SCENE), "--frames", str(FRAMES), "--restart",
                                    "--out", str(out)]), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    seen = []
    t0 = time.monotonic()
    if kill:
        for line in p.stdout:
            seen.append(line)
            if line.strip().startswith("frame ") and int(line.split()[1].split("/")[0]) >= kill_at:
                break
            assert time.monotonic() - t0 < 300, "".join(seen)
        k = subprocess.run(["pkill", "-KILL", "-f", f"__node:={kill}.*{out}"], capture_output=True)
        assert k.returncode == 0, f"no {kill} process to kill; dsim printed:\n" + "".join(seen[-30:])
    rest, err = p.communicate(timeout=300)
    assert p.returncode == 0, "".join(seen) + rest + err
    return json.loads((out / "summary.json").read_text()), "".join(seen) + rest


def _images(bag):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.render.compressed import image_of
    out = {}
    for m in BagReader(bag).messages(topics=["/render/image/compressed"]):
        im = deserialize_message(m.data, CompressedImage)
        t = im.header.stamp.sec * 10**9 + im.header.stamp.nanosec
        out[t] = image_of(im)
    return out


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    from conftest import next_domain_id
    out = tmp_path_factory.mktemp("baseline") / "run"
    s, _ = _run(out, next_domain_id())
    assert s["restarts"] == [] and s["gaps"] == [] and s["springs_broken"] > 0
    return out, s


@pytest.mark.parametrize("node", ["debris_node", "dust_node", "render_node"])
def test_killed_node_restarts_and_the_run_completes(node, baseline, ros_domain, tmp_path):
    from destruction_sim.bag.reader import BagReader
    base_out, base = baseline
    out = tmp_path / "run"
    s, log = _run(out, ros_domain, kill=node)
    assert "restarting it (1/3)" in log
    assert s["failure"] is None and s["frames"] == FRAMES
    assert [(r["node"], r["how"]) for r in s["restarts"]] == [(node, "killed by signal SIGKILL")]
    gap = [g for g in s["gaps"] if g["node"] == f"/{node}"]
    assert len(gap) == 1 and gap[0]["frames_missed"] >= 0
    assert gap[0]["resumed_after"] >= s["restarts"][0]["after_frame"] - 3
    info = BagReader(out / "bag").info()
    assert info.finalized and s["bag_finalized"]
    counts = info.counts()
    # edem's own topics are complete: the lockstep waited for the newcomer instead of dropping
    assert counts["/edem/element_states"] == base["messages_recorded"]["/edem/element_states"] == FRAMES + 1
    assert counts["/edem/broken_springs"] == 1
    own = {"debris_node": "/debris/states", "dust_node": "/dust/grid", "render_node": "/render/image/compressed"}[node]
    missed = gap[0]["frames_missed"]
    # short by the gap, give or take the frame in flight at the kill (published, not yet acked)
    assert base["messages_recorded"][own] - missed - 1 <= counts[own] <= base["messages_recorded"][own] - missed + 1
    assert (out / "reports" / f"{node}.restart1.json").is_file()
    if node == "render_node":
        # frames drawn after the restart equal the run without a fault
        a, b = _images(base_out / "bag"), _images(out / "bag")
        after = sorted(t for t in b if t > sorted(b)[0])[-20:]
        assert after and all(np.array_equal(a[t], b[t]) for t in after)
        assert (out / "run.restart1.mp4").is_file() and (out / "run.mp4").is_file()


def test_edem_node_death_is_not_restarted(ros_domain, tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    out = tmp_path / "run"
    p = subprocess.Popen(netns_cmd([str(EXE), "run", str(SCENE), "--frames", "400", "--restart", "--no-render",
                                    "--out", str(out)]), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    for line in p.stdout:
        if line.strip().startswith("frame ") and int(line.split()[1].split("/")[0]) >= 3:
            break
    assert subprocess.run(["pkill", "-KILL", "-f", f"__node:=edem_node.*{out}"]).returncode == 0
    rest, err = p.communicate(timeout=120)
    assert p.returncode == 1
    assert "node edem_node died (killed by signal SIGKILL)" in err
    assert json.loads((out / "summary.json").read_text())["bag_finalized"] is True
