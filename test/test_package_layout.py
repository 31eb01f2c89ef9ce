"""The colcon install is what `ros2 run destruction_sim <node>` expects on a full ROS install."""
import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "install"


def declared_scripts():
    text = (ROOT / "setup.py").read_text()
    return re.findall(r'^\s+"([a-z_]+)": "destruction_sim\.[a-z_.]+:main",', text, re.M)


def test_package_xml_parses_with_catkin_pkg():
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(ROOT / "package.xml"))
    assert pkg.name == "destruction_sim" and pkg.package_format == 3
    assert any(e.tagname == "build_type" and e.content == "ament_python" for e in pkg.exports)
    msgs = parse_package(str(ROOT / "msg_defs" / "package.xml"))
    assert msgs.name == "destruction_sim_msgs"
    assert "rosidl_interface_packages" in [g.name for g in msgs.member_of_groups]


def test_every_declared_node_is_installed_as_executable():
    scripts = declared_scripts()
    assert {"edem_node", "render_node", "viz_node", "bag_recorder", "bag_player", "dsim"} <= set(scripts)
    libdir = INSTALL / "destruction_sim" / "lib" / "destruction_sim"
    for s in scripts:
        exe = libdir / s
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing or not executable"


def test_ament_index_marker_and_share_files():
    share = INSTALL / "destruction_sim" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "destruction_sim").is_file()
    assert (share / "destruction_sim" / "package.xml").is_file()
    for cfg in (ROOT / "config").glob("*.yaml"):
        assert (share / "destruction_sim" / "config" / cfg.name).exists(), cfg.name
    msgs = INSTALL / "destruction_sim_msgs" / "share"
    assert (msgs / "ament_index" / "resource_index" / "rosidl_interfaces" / "destruction_sim_msgs").is_file()


def test_ament_index_resolves_both_packages():
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    assert Path(get_package_prefix("destruction_sim")) == INSTALL / "destruction_sim"
    assert Path(get_package_share_directory("destruction_sim_msgs")).is_dir()


def test_interfaces_generated_for_cpp_users():
    inc = INSTALL / "destruction_sim_msgs" / "include" / "destruction_sim_msgs" / "destruction_sim_msgs" / "msg"
    assert (inc / "element_states.hpp").is_file()
    assert (INSTALL / "destruction_sim_msgs" / "share" / "destruction_sim_msgs" / "cmake"
            / "destruction_sim_msgsConfig.cmake").is_file()


def test_setup_is_idempotent_and_quick_when_nothing_changed():
    """A second ./setup.sh changes nothing (stamps and the install tree stay as they are)."""
    stamp = INSTALL / ".ds_build"
    before = stamp.stat().st_mtime_ns, sorted(p.name for p in (INSTALL / "destruction_sim" / "lib" / "destruction_sim").iterdir())
    res = subprocess.run([str(ROOT / "setup.sh")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "colcon build" not in res.stdout and "installing" not in res.stdout, res.stdout
    after = stamp.stat().st_mtime_ns, sorted(p.name for p in (INSTALL / "destruction_sim" / "lib" / "destruction_sim").iterdir())
    assert before == after
