"""bench_step (EDEM alone at the scene's step against another, in one process): the two runs
differ in their step only, every figure is there, and bad input is refused with its reason.
No timing threshold: it checks the harness."""
import json
import math
from pathlib import Path

from destruction_sim.bench import bench_step

SMALL = str(Path(__file__).parent / "e2e" / "small_wall_ball.yaml")     # 250 substeps a frame


def test_rows_of_both_steps(tmp_path, capsys):
    out = tmp_path / "step.json"
    assert bench_step.main(["--scene", SMALL, "--against", "300", "--json", str(out)]) == 0
    (r,) = json.loads(out.read_text())
    assert (r["scene"]["substeps_per_frame"], r["against"]["substeps_per_frame"]) == (250, 300)
    assert r["frames"] == 59                                 # 1 s at 60 Hz, after one warm-up frame
    for k in ("scene", "against"):
        assert 0 < r[k]["mean_ms"] <= r[k]["p99_ms"] <= r[k]["worst_ms"] and r[k]["springs_broken"] > 0
    assert math.isfinite(r["speedup_mean"]) and r["speedup_mean"] > 0
    assert "250 substeps" in capsys.readouterr().out


def test_bad_input_is_named(capsys):
    assert bench_step.main(["--scene", SMALL, "--against", "0"]) == 2
    assert "--against 0: must be >= 1" in capsys.readouterr().err
    assert bench_step.main(["--scene", SMALL, "--against", "100"]) == 2      # 1.7e-4 s: above the allowed step
    assert "is unstable" in capsys.readouterr().err
    assert bench_step.main(["--scene", "no_such_scene"]) == 2
    assert "unknown scene 'no_such_scene'" in capsys.readouterr().err
