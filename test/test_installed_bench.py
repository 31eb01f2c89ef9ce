"""``dsim bench`` and the scene lookup work from the installed package alone: a copy of the
package outside the checkout (no config/ or bench/ beside it) finds the scenes through the
install's share dir and imports every benchmark as a module."""
import os
import shutil
import subprocess
import sys

from harness import ROOT

PROBE = r"""
import sys
import destruction_sim, destruction_sim.bench.suite as suite
from destruction_sim.core import scene_files
assert destruction_sim.__file__.startswith(sys.argv[1]), destruction_sim.__file__
p = scene_files.scene_path("wall_ball")
assert p.startswith(sys.argv[2]), p                     # the install's share/destruction_sim/config
assert suite.YADE_SCRIPT.is_file(), suite.YADE_SCRIPT   # package data, beside the module
from destruction_sim.bench import bench_edem, bench_debris_dust, bench_graph, bench_render, bench_transport, report
from destruction_sim.cli import dsim
sys.exit(dsim.main(["bench", "--help"]))
"""


def test_bench_and_scenes_from_a_copy_of_the_package(tmp_path):
    site = tmp_path / "site"
    shutil.copytree(ROOT / "destruction_sim", site / "destruction_sim",
                    ignore=shutil.ignore_patterns("__pycache__"))
    # the environment of tools/env.sh without the checkout (and colcon's link back to it)
    path = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
            if p and os.path.realpath(p) not in (str(ROOT), str(ROOT / "build" / "destruction_sim"))]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site)] + path))
    share = ROOT / "install" / "destruction_sim" / "share" / "destruction_sim"
    r = subprocess.run([sys.executable, "-c", PROBE, str(site), str(share)], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "--quick" in r.stdout and "--only" in r.stdout
