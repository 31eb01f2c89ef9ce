"""edem_node as other software sees it: the spawn service and the PoseStamped impactor.

edem_node runs realtime on a small scene in a private network namespace; a peer process
(io_peer.py) calls the spawn service with a NaN velocity (refused, with a reason, node
stays up), spawns a kinematic ball, drives it with a PoseStamped stream (the element
follows), sends a pose in an unknown frame (ignored) and floods the service (rate limited,
counted).
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
HERE = Path(__file__).parent


def test_spawn_service_and_pose_driven_impactor(ros_domain, tmp_path):
    edem = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "edem_node"
    report = tmp_path / "edem.json"
    script = (f'"{edem}" --ros-args --params-file "{HERE / "small_wall.yaml"}" -p mode:=realtime '
              f'-p report_file:={report} > {tmp_path / "edem.log"} 2>&1 & E=$!; '
              f'"{sys.executable}" "{HERE / "io_peer.py"}" 90; kill -INT $E; wait $E; echo "EDEM_RC=$?"')
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    res = subprocess.run(netns_cmd(["bash", "-c", script]), env=env, capture_output=True, text=True, timeout=300)
    out = res.stdout.splitlines()
    log = (tmp_path / "edem.log").read_text() if (tmp_path / "edem.log").exists() else ""
    assert "DONE" in out, res.stdout + res.stderr[-2000:] + log[-3000:]
    fails = [ln for ln in out if ln.startswith("FAIL")]
    assert not fails, "\n".join(fails) + "\n" + log[-3000:]
    assert {"OK nan_refused", "OK spawn_accepted", "OK pose_followed", "OK foreign_frame_ignored",
            "OK flood_rate_limited", "OK still_serving", "OK repeat_same_object"} <= set(out)
    assert "EDEM_RC=0" in out, log[-3000:]
    import json
    rep = json.loads(report.read_text())
    assert rep["rejected"]["spawn"] >= 1 + 15 and rep["rejected"]["pose"] >= 1   # NaN + the flood
    assert rep["accepted"]["spawn"] >= 1 and rep["accepted"]["pose"] > 10
    assert rep["accepted"]["spawn_repeat"] == 1


def test_named_scene_takes_the_nodes_own_overrides(ros_domain, tmp_path):
    """-p scene:=wall_ball -p wall.elements:=300 (and a radius that makes 300 a bonded solid): the
    overrides amend the named scene."""
    import json
    edem = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "edem_node"
    report = tmp_path / "edem.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    res = subprocess.run(netns_cmd([str(edem), "--ros-args", "-p", "scene:=wall_ball", "-p", "wall.elements:=300",
                                    "-p", "wall.element_radius:=0.03",
                                    "-p", "frames:=1", "-p", f"report_file:={report}"]),
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(report.read_text())["elements"] == 300 + 1        # the wall and the ball


def test_waiting_for_subscribers_that_never_come_is_an_error(ros_domain, tmp_path):
    """-p wait_for_subscribers:=1 with nothing subscribed to the fractures: frame 0 never goes
    out, and after startup_timeout_s the node fails saying what it waited for."""
    edem = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "edem_node"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    res = subprocess.run(netns_cmd([str(edem), "--ros-args", "--params-file", str(HERE / "small_wall.yaml"),
                                    "-p", "mode:=realtime", "-p", "frames:=3", "-p", "wait_for_subscribers:=1",
                                    "-p", "startup_timeout_s:=2.0", "-p", "progress:=true"]),
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode != 0, res.stdout[-2000:]
    assert ("wait_for_subscribers: 1 subscriptions to /edem/element_fractures asked for, 0 matched"
            in res.stderr), res.stderr[-3000:]
    assert "PROGRESS" not in res.stdout        # no frame went out
