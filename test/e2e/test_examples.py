"""examples/ run as a user runs them, their output checked against a bag's contents.

The two example packages are built with colcon (on this checkout's install, as a user's
workspace would be) once per module. Then:

* the fracture subscribers (rclpy ``damage_summary``, C-on-rcl ``fracture_listener``) run
  next to ``dsim play`` of the sample bag, and next to a live ``dsim run``: every event
  message they print, and the per-object totals, are what the bag holds;
* ``spawn_impactor`` and ``impactor_path`` run against a live edem_node whose topics a
  recorder writes to a bag: the object they spawned is in the recorded geometry under the
  id they printed, the poses recorded on /edem/impactor_pose are ones they printed, and
  edem_node took them (its report) and spawned its kinematic ball on the first.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from harness import ROOT, STOP_FN, run_in_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns]
HERE = Path(__file__).parent
SAMPLE = ROOT / "bags" / "samples" / "wall_ball_3frames"


@pytest.fixture(scope="module")
def examples(tmp_path_factory):
    ws = tmp_path_factory.mktemp("examples_ws")
    cmd = ["colcon", "--log-base", str(ws / "log"), "build", "--base-paths", str(ROOT / "examples"),
           "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
           "--event-handlers", "console_direct-"]
    res = subprocess.run(["nice", "-n", "10", *cmd], capture_output=True, text=True, timeout=600, cwd=ws)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    inst = ws / "install"
    return {"c": inst / "destruction_sim_c_listener" / "lib" / "destruction_sim_c_listener" / "fracture_listener",
            "py": inst / "destruction_sim_examples" / "lib" / "destruction_sim_examples",
            "pythonpath": str(next((inst / "destruction_sim_examples" / "lib").glob("python3*/site-packages")))}


def bag_events(bag: Path) -> dict:
    """What the example subscribers should print for ``bag``: per-message (frame, count,
    energy) of the fractures, (frame, count) of the breaks, per-object totals."""
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.nodes.bag_recorder import import_type
    r = BagReader(bag)
    types = {t.name: t.type for t in r.info().topics}
    out = {"fractures": [], "breaks": [], "records": [], "totals": {}}
    geom = None
    frac, energy, broken = defaultdict(int), defaultdict(float), defaultdict(int)
    msgs = list(r.messages(topics=["/edem/element_geometry", "/edem/element_fractures", "/edem/spring_breaks"]))
    for m in msgs:
        if m.topic == "/edem/element_geometry":
            geom = deserialize_message(m.data, import_type(types[m.topic]))
    names, obj_of = list(geom.object_names), np.asarray(geom.object_ids, dtype=np.int64)
    for m in msgs:
        msg = deserialize_message(m.data, import_type(types[m.topic]))
        if m.topic == "/edem/element_fractures":
            e = np.asarray(msg.fracture_energies, dtype=np.float64)
            out["fractures"].append((int(msg.frame), int(msg.count), round(float(e.sum()), 4)))
            out["records"] += [(int(a), int(b)) for a, b in zip(msg.elements, msg.object_ids)]
            for o, ei in zip(msg.object_ids, e):
                frac[names[o]] += 1
                energy[names[o]] += float(ei)
        elif m.topic == "/edem/spring_breaks":
            out["breaks"].append((int(msg.frame), int(msg.count)))
            for a in msg.elements_a:
                broken[names[obj_of[a]]] += 1
    for n in set(frac) | set(broken):
        out["totals"][n] = (frac[n], round(energy[n], 4), broken[n])
    return out


def parse_summary(text: str) -> dict:
    out = {"fractures": [], "breaks": [], "totals": {}}
    final = text.split("FINAL", 1)[1] if "FINAL" in text else ""
    for m in re.finditer(r"^FRACTURES frame=(\d+) count=(\d+) energy_J=([-\d.]+)$", text, re.M):
        out["fractures"].append((int(m[1]), int(m[2]), float(m[3])))
    for m in re.finditer(r"^BREAKS frame=(\d+) count=(\d+)$", text, re.M):
        out["breaks"].append((int(m[1]), int(m[2])))
    for m in re.finditer(r"^TOTAL object=(\S+) fractured=(\d+) energy_J=([-\d.]+) springs_broken=(\d+)$", final, re.M):
        out["totals"][m[1]] = (int(m[2]), float(m[3]), int(m[4]))
    return out


def parse_c(text: str) -> dict:
    out = {"fractures": [], "records": []}
    for m in re.finditer(r"^FRACTURES frame=(\d+) count=(\d+) energy_J=([-\d.]+)$", text, re.M):
        out["fractures"].append((int(m[1]), int(m[2]), float(m[3])))
    for m in re.finditer(r"^  element=(\d+) object=(\d+) ", text, re.M):
        out["records"].append((int(m[1]), int(m[2])))
    return out


def _close(a, b):
    """Same messages; energies printed to 4 decimals (float32 sums: allow 1e-3 J)."""
    return len(a) == len(b) and all(x[:2] == y[:2] and abs(x[2] - y[2]) <= 1e-3 for x, y in zip(a, b))


def check_subscribers(out: Path, bag: Path) -> None:
    """Both subscribers printed every event of ``bag``; a failure shows every log of the run."""
    try:
        _check_subscribers(out, bag)
    except AssertionError as e:
        raise AssertionError(f"{e}{_logs(out)}") from None


def _check_subscribers(out: Path, bag: Path) -> None:
    want = bag_events(bag)
    assert want["fractures"] and want["breaks"], want                  # the bag has events to check
    py, c = (out / "summary.txt").read_text(), (out / "c.txt").read_text()
    got = parse_summary(py)
    assert _close(sorted(got["fractures"]), sorted(want["fractures"])), (got["fractures"], want["fractures"])
    assert sorted(got["breaks"]) == sorted(want["breaks"])
    assert got["totals"].keys() == want["totals"].keys(), (got["totals"], want["totals"])
    for n, (f, e, b) in want["totals"].items():
        gf, ge, gb = got["totals"][n]
        assert (gf, gb) == (f, b) and abs(ge - e) <= 1e-3, (n, got["totals"][n], want["totals"][n])
    gc = parse_c(c)
    assert _close(sorted(gc["fractures"]), sorted(want["fractures"])), (gc["fractures"], want["fractures"])
    assert sorted(gc["records"]) == sorted(want["records"])
    assert f"TOTAL messages={len(want['fractures'])} fractures={len(want['records'])}" in c


def _logs(out: Path) -> str:
    return "".join(f"\n--- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in sorted(out.glob("*.txt")))


def subscribers_script(examples, out: Path, body: str) -> str:
    """Start both subscribers, wait until they listen, run ``body``, stop them (SIGINT)."""
    return "\n".join([
        "set -u", STOP_FN,
        f'PYTHONPATH="{examples["pythonpath"]}:$PYTHONPATH" "{sys.executable}" -u "{examples["py"]}/damage_summary" '
        f'> "{out}/summary.txt" 2>&1 & S=$!',
        f'"{examples["c"]}" > "{out}/c.txt" 2>&1 & C=$!',
        f'for i in $(seq 600); do grep -q LISTENING "{out}/c.txt" && grep -q LISTENING "{out}/summary.txt" '
        f'&& break; sleep 0.1; done',
        "sleep 2",            # discovery: the player / edem_node should see both subscriptions
        body,
        "sleep 1; stop SUMMARY $S; stop C $C",
    ])


def test_subscribers_against_dsim_play(examples, ros_domain, tmp_path):
    body = f'"{sys.executable}" -m destruction_sim.cli.dsim play "{SAMPLE}" --log-dir "{tmp_path}/play" > "{tmp_path}/play.txt" 2>&1'
    res = run_in_netns(subscribers_script(examples, tmp_path, body), timeout=180,
                       env={"ROS_DOMAIN_ID": str(ros_domain)})
    assert "SUMMARY_RC=0" in res.stdout and "C_RC=0" in res.stdout, res.stdout + res.stderr + _logs(tmp_path)
    check_subscribers(tmp_path, SAMPLE)


def test_subscribers_against_a_live_graph(examples, ros_domain, tmp_path):
    # --wait-for-subscribers 2: frame 0 waits for both listeners (a CI run without it started
    # before discovery showed them and they got no event); the ball starts 2 m further back, so
    # the first events come ~6 frames in, after the run is under way
    scene = tmp_path / "late_ball.yaml"
    scene.write_text((HERE / "small_wall_ball.yaml").read_text().replace("center: [0.0, -0.15, 0.2]",
                                                                         "center: [0.0, -2.15, 0.2]"))
    assert "-2.15" in scene.read_text()
    body = (f'"{sys.executable}" -m destruction_sim.cli.dsim run "{scene}" --frames 20 '
            f'--wait-for-subscribers 2 --no-render --out "{tmp_path}/run" > "{tmp_path}/run.txt" 2>&1; echo "RUN_RC=$?"')
    res = run_in_netns(subscribers_script(examples, tmp_path, body), timeout=400,
                       env={"ROS_DOMAIN_ID": str(ros_domain)})
    assert "RUN_RC=0" in res.stdout, res.stdout + (tmp_path / "run.txt").read_text()[-3000:]
    assert "SUMMARY_RC=0" in res.stdout and "C_RC=0" in res.stdout, res.stdout + res.stderr + _logs(tmp_path)
    check_subscribers(tmp_path, tmp_path / "run" / "bag")


def test_spawn_and_impactor_path_against_a_live_graph(examples, ros_domain, tmp_path):
    lib = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
    py = f'PYTHONPATH="{examples["pythonpath"]}:$PYTHONPATH" "{sys.executable}" -u "{examples["py"]}'
    o = tmp_path
    script = "\n".join([
        "set -u", STOP_FN,
        f'"{lib}/bag_recorder" --ros-args -p output:="{o}/bag" -p "topics:=[\'/edem/impactor_pose\',\'/edem/element_geometry\']" '
        f'> "{o}/rec.log" 2>&1 & R=$!',
        f'"{lib}/edem_node" --ros-args --params-file "{HERE / "small_wall.yaml"}" -p mode:=realtime '
        f'-p report_file:="{o}/edem.json" > "{o}/edem.log" 2>&1 & E=$!',
        f'{py}/spawn_impactor" --ros-args -p object_name:=thrown_ball > "{o}/spawn.txt" 2>&1; echo "SPAWN_RC=$?"',
        f'{py}/impactor_path" --ros-args -p speed:=1.0 -p hold_s:=0.5 -p min_subscribers:=2 '
            f'> "{o}/path.txt" 2>&1; echo "PATH_RC=$?"',
        "sleep 1; stop EDEM $E; stop REC $R",
    ])
    res = run_in_netns(script, timeout=300, env={"ROS_DOMAIN_ID": str(ros_domain)})
    logs = "".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in o.glob("*.txt")) + (o / "edem.log").read_text()[-3000:]
    for k in ("SPAWN_RC=0", "PATH_RC=0", "EDEM_RC=0", "REC_RC=0"):
        assert k in res.stdout, res.stdout + logs
    # the spawned ball is in the geometry edem_node re-sent, under the id the example printed
    m = re.search(r"^SPAWNED object_id=(\d+) name=thrown_ball$", (o / "spawn.txt").read_text(), re.M)
    assert m, logs
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.nodes.bag_recorder import import_type
    from destruction_sim_msgs.msg import ElementGeometry
    r = BagReader(o / "bag")
    geoms = [deserialize_message(x.data, ElementGeometry) for x in r.messages(topics=["/edem/element_geometry"])]
    assert geoms[-1].object_names[int(m[1])] == "thrown_ball", list(geoms[-1].object_names)
    # every recorded pose is one the example printed, in order, and most of them arrived
    printed = [tuple(float(v) for v in p) for p in
               re.findall(r"^POSE i=\d+ t=[\d.]+ x=([-\d.]+) y=([-\d.]+) z=([-\d.]+)$", (o / "path.txt").read_text(), re.M)]
    assert len(printed) >= 50 and printed[0] == (0.0, -0.3, 0.2) and printed[-1] == (0.0, 0.3, 0.2), printed[:3]
    cls = import_type("geometry_msgs/msg/PoseStamped")
    recorded = [deserialize_message(x.data, cls).pose.position for x in r.messages(topics=["/edem/impactor_pose"])]
    recorded = [(round(p.x, 4), round(p.y, 4), round(p.z, 4)) for p in recorded]
    assert len(recorded) >= 0.5 * len(printed), (len(recorded), len(printed))
    it = iter(printed)
    assert all(any(abs(a[1] - b[1]) < 1e-4 and abs(a[2] - b[2]) < 1e-4 for b in it) for a in recorded)
    # edem_node keeps the newest pose only (keep_last(1)): at least a few per simulated frame
    # ran, and the first one made it spawn its kinematic ball, named in the geometry
    rep = json.loads((o / "edem.json").read_text())
    assert rep["accepted"]["pose"] >= 10 and rep["rejected"]["pose"] == 0 and rep["accepted"]["spawn"] == 1, rep
    assert "impactor" in list(geoms[-1].object_names), list(geoms[-1].object_names)
