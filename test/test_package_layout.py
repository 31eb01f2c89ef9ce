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


# import name -> rosdep key, for the Python libraries that have one
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "numba": "python3-numba", "zstandard": "python3-zstandard", "lz4": "python3-lz4",
               "PIL": "python3-pil"}
# imports with no exec_depend of their own: numba's llvmlite; imageio_ffmpeg is optional; yade is
# bench/yade_wall.py's own interpreter (the script is run by yade, never imported)
WITHOUT_KEY = {"llvmlite", "imageio_ffmpeg", "yade"}


def _top_level_imports(root: Path) -> set[str]:
    import ast
    mods = set()
    for f in root.rglob("*.py"):
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.Import):
                mods |= {a.name.split(".")[0] for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                mods.add(n.module.split(".")[0])
    return mods


def _pip_names() -> set[str]:
    names = set()
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            names.add(line.split("==")[0].strip().lower().replace("-", "_"))
    return names


def test_exec_depends_cover_every_import():
    """rosdep installs what package.xml declares: every ROS package the code imports is an
    exec_depend (and every ROS exec_depend is imported); every other library has its rosdep
    key, or is a pip requirement pinned in constraints.txt."""
    import sys
    from ament_index_python.packages import get_packages_with_prefixes
    from catkin_pkg.package import parse_package
    declared = {d.name for d in parse_package(str(ROOT / "package.xml")).exec_depends}
    ros = set(get_packages_with_prefixes())
    imports = _top_level_imports(ROOT / "destruction_sim") - {"destruction_sim"}
    ros_imports = {m for m in imports if m in ros}
    assert {"rclpy", "destruction_sim_msgs", "tf2_msgs"} <= ros_imports   # the scan sees them
    assert ros_imports - declared == set(), "imported ROS packages missing from package.xml"
    assert {d for d in declared if d in ros} - ros_imports == set(), "exec_depends nothing imports"
    pip = _pip_names()
    for m in sorted(imports - ros_imports - set(sys.stdlib_module_names) - WITHOUT_KEY):
        if m in ROSDEP_KEYS:
            assert ROSDEP_KEYS[m] in declared, f"{m}: exec_depend {ROSDEP_KEYS[m]} missing"
        else:
            assert m.lower() in pip, f"{m}: neither a rosdep key in package.xml nor pinned in constraints.txt"


def test_every_package_file_is_declared():
    """A plain (not --symlink-install) colcon build installs only what setup.py declares: every
    shader and every config file (meshes included) must be matched by it."""
    import fnmatch
    text = (ROOT / "setup.py").read_text()
    assert 'package_data={PACKAGE: ["render/shaders/*"]}' in text
    shaders = [p for p in (ROOT / "destruction_sim" / "render" / "shaders").iterdir() if p.is_file()]
    assert len(shaders) >= 11 and all(fnmatch.fnmatch(f"render/shaders/{p.name}", "render/shaders/*") for p in shaders)
    for p in (ROOT / "config").rglob("*"):
        if p.is_file():
            rel = p.relative_to(ROOT).as_posix()
            assert fnmatch.fnmatch(rel, "config/*.yaml") or fnmatch.fnmatch(rel, "config/meshes/*"), \
                f"{rel} is not installed by setup.py's data_files"


def test_readme_lists_every_node_parameter():
    """README's parameter tables are tools/param_table.py's output from the nodes' own
    declarations (run it and paste its block after adding or changing a parameter)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("param_table", ROOT / "tools" / "param_table.py")
    pt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pt)
    block = pt.readme_block((ROOT / "README.md").read_text())
    assert block is not None, "README.md has no generated parameter block"
    assert block == pt.table(), "README's parameter tables differ from the nodes: run python tools/param_table.py"
    for node in pt.NODES:
        assert f"`{node}`" in block
    edem = dict((r[0], r) for r in pt.declarations("edem_node") + pt.declarations("repeated_impact"))
    assert edem["join_wait_s"][2] == "s" and edem["impact_radius"][3] == "0.001 .. 10.0"
