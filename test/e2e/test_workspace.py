"""A ROS user's day as README's "Using it from a full ROS 2 Jazzy install" tells it.

* ``test_nodes_started_by_hand``: every node executable of this checkout's install started
  by hand, without dsim, each with the installed ``wall_ball.yaml`` (its wall made 256 elements by ``-p``, for time) and nothing of the
  graph's wiring (no ``consumers``, no ``use_sim_time`` on the command line): the
  consumers join the offline lockstep by their READY, render_node draws every frame, the
  recorder's bag holds every frame, viz_node publishes, bag_player replays the bag.
* ``test_readme_workspace_plain_build`` (slow, a few minutes: it builds the interfaces from
  scratch): a fresh workspace, a ``git clone`` of this repository into its ``src/``,
  ``tools/ros_underlay.sh`` standing in for ``/opt/ros/jazzy/setup.bash`` (the wheels in
  the venv, and setup.sh's TFMessage-only tf2_msgs where no wheel has it), README's own
  ``colcon build`` line run verbatim (a plain install, no symlinks), ``source
  install/setup.bash``, then the same graph from ``install/destruction_sim/lib/``.
  Only the commit is cloned: uncommitted changes are not under test.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from harness import ROOT, run_in_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns]

FRAMES = 3          # edem_node publishes frames 0..3


def graph_script(lib: Path, params: Path, out: Path, prologue: str = "") -> str:
    """bash: the nodes as a user starts them by hand, consumers first, then edem_node."""
    L, P, O = str(lib), str(params), str(out)
    node = lambda exe, extra, log: f'"{L}/{exe}" --ros-args --params-file "{P}" {extra} > "{O}/{log}.log" 2>&1 &'  # noqa: E731
    return "\n".join([
        prologue, "set -u",           # after the prologue: colcon's setup.bash reads unset variables
        node("bag_recorder", f'-p output:="{O}/bag" -p stats_file:="{O}/recorder.json"', "recorder"), "R=$!",
        node("debris_node", f'-p report_file:="{O}/debris.json"', "debris"), "D=$!",
        node("dust_node", f'-p report_file:="{O}/dust.json"', "dust"), "U=$!",
        node("render_node", f'-p width:=320 -p height:=180 -p report_file:="{O}/render.json"', "render"), "N=$!",
        node("viz_node", f'-p report_file:="{O}/viz.json"', "viz"), "V=$!",
        f'"{L}/edem_node" --ros-args --params-file "{P}" -p frames:={FRAMES} -p wall.elements:=256 -p wall.element_radius:=0.03 -p report_file:="{O}/edem.json" '
        f'> "{O}/edem.log" 2>&1; echo "EDEM_RC=$?"',
        "sleep 1",
        "for p in $V $N $U $D; do kill -INT $p; done; for p in $V $N $U $D; do wait $p; echo \"RC $p=$?\"; done",
        'kill -INT $R; wait $R; echo "RECORDER_RC=$?"',
        f'"{L}/bag_player" --ros-args -p bag:="{O}/bag" > "{O}/player.log" 2>&1; echo "PLAYER_RC=$?"',
    ])


def check_graph(res, out: Path) -> None:
    logs = {p.stem: p.read_text(errors="replace")[-3000:] for p in out.glob("*.log")}
    why = res.stdout + res.stderr[-2000:] + "\n".join(f"--- {k}\n{v}" for k, v in logs.items())
    assert "EDEM_RC=0" in res.stdout and "RECORDER_RC=0" in res.stdout and "PLAYER_RC=0" in res.stdout, why
    assert all(rc == "0" for rc in re.findall(r"^RC \d+=(\d+)$", res.stdout, re.M)), why
    edem_log = logs["edem"]
    for n in ("/debris_node", "/dust_node", "/render_node", "/bag_recorder"):
        assert f"{n} joined (READY)" in edem_log, why          # open join, logged
    assert "/viz_node joined" not in edem_log                   # viz acks nothing
    render = json.loads((out / "render.json").read_text())
    assert render["frames_drawn"] == FRAMES + 1, render
    from destruction_sim.bag.reader import BagReader
    counts = {t.name: t.message_count for t in BagReader(out / "bag").info().topics}
    assert counts["/edem/element_states"] == FRAMES + 1 and counts["/render/image/compressed"] == FRAMES + 1, counts
    assert counts["/debris/states"] == FRAMES + 1 and counts["/dust/grid"] == FRAMES + 1, counts
    viz = json.loads((out / "viz.json").read_text())
    assert viz["published"].get("/viz/elements", 0) >= 1, viz
    played = json.loads([ln for ln in logs["player"].splitlines() if ln.startswith("{")][-1])
    assert played["published"]["/edem/element_states"] == FRAMES + 1, played


def test_nodes_started_by_hand(ros_domain, tmp_path):
    install = ROOT / "install" / "destruction_sim"
    res = run_in_netns(graph_script(install / "lib" / "destruction_sim",
                                    install / "share" / "destruction_sim" / "config" / "wall_ball.yaml", tmp_path),
                       timeout=400, env={"ROS_DOMAIN_ID": str(ros_domain)})
    check_graph(res, tmp_path)


def readme_build_line() -> str:
    text = (ROOT / "README.md").read_text()
    sec = text.split("## Using it from a full ROS 2 Jazzy install", 1)[1]
    lines = [ln.split("#", 1)[0].strip() for ln in sec.splitlines() if ln.startswith("colcon build")]
    assert len(lines) == 1, lines
    return lines[0]


def copy_kernel_cache(src_pkg: Path, dst_pkg: Path) -> int:
    """numba's on-disk cache of this checkout, next to the installed copies of the same
    sources (numba keys it on the source's mtime and size, which the clone was given): the
    nodes then load the kernels instead of compiling them for minutes. A file whose source
    differs is simply compiled again."""
    n = 0
    for f in src_pkg.rglob("__pycache__/*.nb[ic]"):
        dst = dst_pkg / f.relative_to(src_pkg)
        if dst.parent.parent.is_dir():
            dst.parent.mkdir(exist_ok=True)
            shutil.copy2(f, dst)
            n += 1
    return n


@pytest.mark.slow
@pytest.mark.long
def test_readme_workspace_plain_build(ros_domain, tmp_path):
    ws = tmp_path / "ws"
    src = ws / "src" / "destruction_sim"
    src.parent.mkdir(parents=True)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(src)], check=True, timeout=120)
    # git gives checkout times; numba's cache (copied in below) is keyed on the sources' mtimes
    for f in src.rglob("*.py"):
        here = ROOT / f.relative_to(src)
        if here.is_file():
            st = here.stat()
            os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    underlay = [str(ROOT / ".venv")] + ([str(ROOT / "install" / "tf2_msgs")]
                                         if (ROOT / "install" / "tf2_msgs").is_dir() else [])
    line = readme_build_line()
    assert "--symlink-install" not in line
    build = (f'set -e; cd "{ws}"; . src/destruction_sim/tools/ros_underlay.sh {" ".join(underlay)}; '
             f'nice -n 10 {line} --event-handlers console_direct- > build.log 2>&1; '
             'ls install; date +%s')
    res = subprocess.run(["bash", "-c", f"date +%s; {build}"], capture_output=True, text=True, timeout=900)
    log = (ws / "build.log").read_text()[-4000:] if (ws / "build.log").exists() else ""
    assert res.returncode == 0, res.stdout + res.stderr + log
    t0, *names, t1 = res.stdout.split()
    print(f"workspace build ({line}): {int(t1) - int(t0)} s")
    assert {"destruction_sim", "destruction_sim_msgs"} <= set(names), names
    inst = ws / "install" / "destruction_sim"
    pkg = next((inst / "lib").glob("python3*/site-packages/destruction_sim"))
    assert not pkg.is_symlink() and not (pkg / "nodes" / "edem_node.py").is_symlink()     # a plain install
    shaders = {p.name for p in (ROOT / "destruction_sim" / "render" / "shaders").iterdir()}
    assert {p.name for p in (pkg / "render" / "shaders").iterdir()} >= shaders
    copy_kernel_cache(ROOT / "destruction_sim", pkg)
    out = tmp_path / "run"
    out.mkdir()
    prologue = (f'cd "{ws}"; . src/destruction_sim/tools/ros_underlay.sh {" ".join(underlay)}; '
                'source install/setup.bash')
    script = graph_script(inst / "lib" / "destruction_sim", inst / "share" / "destruction_sim" / "config" /
                          "wall_ball.yaml", out, prologue)
    # the nodes run from the workspace only: nothing of this checkout on their path
    env = {k: v for k, v in os.environ.items()}
    for k in ("PYTHONPATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "LD_LIBRARY_PATH"):
        env.pop(k, None)
    env["PATH"] = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
    env["ROS_DOMAIN_ID"] = str(ros_domain)
    res = subprocess.run(["unshare", "--net", "--", "bash", "-c", "ip link set lo up && exec bash -c \"$0\"",
                          script], env=env, capture_output=True, text=True, timeout=600)
    check_graph(res, out)
    for f in (out / "edem.log", out / "render.log"):
        assert str(ROOT) not in f.read_text()
