"""A node killed mid-run (kill -9) stops `dsim run` with a message naming it and how it
died, every other node shuts down cleanly and the bag up to the fault is readable:
finalized when a processing node died (the recorder stops last), recovered by our reader
from the unfinished file when the recorder itself was killed."""
import json
import os
import subprocess
import time

import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
SMALL = ROOT / "test" / "e2e" / "small_wall.yaml"   # quick to build: these tests are about processes
EXE = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
WINDOW = 2          # edem_node's default lockstep_window


def _run_and_kill(node, out, domain, kill_at=3, render=False):
    """Start `dsim run`, kill -9 ``node`` once frame ``kill_at`` was shown; return
    (returncode, stdout, stderr, last frame shown before the kill)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    p = subprocess.Popen(netns_cmd([str(EXE), "run", str(SMALL), "--frames", "400", "--out", str(out)]
                                   + ([] if render else ["--no-render"])), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    t0 = time.monotonic()
    seen = []
    shown = -1
    for line in p.stdout:
        seen.append(line)
        if line.strip().startswith("frame "):
            shown = int(line.split()[1].split("/")[0])
            if shown >= kill_at:
                break
        assert time.monotonic() - t0 < 300, "".join(seen)
    killed = subprocess.run(["pkill", "-KILL", "-f", f"__node:={node}.*{out}"], capture_output=True)
    assert killed.returncode == 0, f"no {node} process to kill"
    rest, err = p.communicate(timeout=120)
    return p.returncode, "".join(seen) + rest, err, shown


@pytest.mark.parametrize("node", ["debris_node", "dust_node", "render_node"])
def test_killed_node_is_named_and_the_bag_survives(node, ros_domain, tmp_path):
    from destruction_sim.bag.reader import BagReader
    out = tmp_path / "run"
    rc, log, err, _ = _run_and_kill(node, out, ros_domain, render=(node == "render_node"))
    assert rc == 1, log + err
    assert f"node {node} died (killed by signal SIGKILL)" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["failure"] == f"node {node} died (killed by signal SIGKILL)"
    # the others were stopped, not killed: each shut down on SIGINT
    assert all(v == "exit status 0" for n, v in s["exit"].items() if n != node), s["exit"]
    assert s["exit"][node] == "killed by signal SIGKILL"
    assert s["bag_finalized"] is True
    info = BagReader(out / "bag").info()
    assert info.finalized and info.counts()["/edem/element_states"] >= 4
    assert s["messages_recorded"]["/edem/element_states"] == info.counts()["/edem/element_states"]


def test_killed_recorder_stops_the_run_and_its_bag_is_recovered(ros_domain, tmp_path):
    """kill -9 of bag_recorder: the run stops (exit 1, the recorder named), the other nodes
    shut down cleanly; the bag has no footer and no metadata.yaml, yet every frame the
    recorder acknowledged is read back from the complete chunks, and `dsim info` and
    `dsim play` say it was recovered by scanning."""
    from rclpy.serialization import deserialize_message
    from destruction_sim_msgs.msg import ElementStates
    from destruction_sim.bag.reader import BagReader
    out = tmp_path / "run"
    rc, log, err, shown = _run_and_kill("bag_recorder", out, ros_domain, kill_at=5)
    assert rc == 1, log + err
    assert "node bag_recorder died (killed by signal SIGKILL)" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["failure"] == "node bag_recorder died (killed by signal SIGKILL)"
    assert all(v == "exit status 0" for n, v in s["exit"].items() if n != "bag_recorder"), s["exit"]
    assert s["bag_finalized"] is False
    bag = out / "bag"
    assert not (bag / "metadata.yaml").exists()
    r = BagReader(bag)
    frames = [deserialize_message(m.data, ElementStates).frame
              for m in r.messages(topics=["/edem/element_states"])]
    # edem showed frame `shown`, so the recorder had acked shown - WINDOW, and it acks a
    # frame only after its chunk is in the OS: all of 0..shown-WINDOW are on disk
    assert frames == list(range(len(frames))), frames
    assert frames[-1] >= shown - WINDOW, (frames, shown)
    info = r.info()
    assert not info.finalized
    assert info.counts()["/edem/element_geometry"] == 1 and info.counts()["/tf_static"] == 1
    kinds = {type(e).__name__ for e in r.problems}
    assert "MetadataError" in kinds and kinds <= {"MetadataError", "BagTruncatedError"}, r.problems
    # dsim info: the readable prefix, and that it was recovered
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    pi = subprocess.run([str(EXE), "info", str(bag)], env=env, capture_output=True, text=True, timeout=60)
    assert pi.returncode == 0, pi.stderr
    assert "Finalized:         no (read by scanning" in pi.stdout and "MetadataError" in pi.stdout
    assert f"Count: {len(frames)} " in pi.stdout.split("/edem/element_states")[1].split("\n")[0]
    # dsim play: plays the readable prefix and reports the problems, exit 0
    pp = subprocess.run(netns_cmd([str(EXE), "play", str(bag), "--rate", "20", "--log-dir", str(tmp_path / "play")]),
                        env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert pp.returncode == 0, pp.stdout + pp.stderr
    report = json.loads([ln for ln in pp.stdout.splitlines() if ln.startswith("{")][-1])
    assert report["published"]["/edem/element_states"] == len(frames)
    assert any("MetadataError" in p for p in report["problems"])
    assert "Traceback" not in pp.stdout + pp.stderr


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_interrupted_run_stops_every_node_cleanly_and_finalizes_the_bag(ros_domain, tmp_path, sig):
    import signal
    from destruction_sim.bag.reader import BagReader
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    p = subprocess.Popen(netns_cmd([str(EXE), "run", str(SMALL), "--frames", "400", "--no-render",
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
