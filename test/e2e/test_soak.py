"""The soak's CI version: 60 s of wall time in realtime mode with a steel ball launched at
the 128-element test wall every simulated second (test/e2e/soak_wall.yaml), then the
soak's checks (destruction_sim/cli/soak.py): resident memory of every node flat after
warm-up, every event published is in the bag, no growth of the pipeline latency. The
10-minute version: `python -m destruction_sim.cli.soak --minutes 10` (see its docstring)."""
import json
import os
import sys

import pytest

from harness import ROOT, run_in_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.long]


def test_soak_60s(ros_domain, tmp_path):
    from destruction_sim.cli.soak import analyze, check
    out = tmp_path / "soak"
    r = run_in_netns(f'"{sys.executable}" -m destruction_sim.cli.soak --minutes 1 --out "{out}"', timeout=400,
                     env={"ROS_DOMAIN_ID": str(ros_domain), "PYTHONPATH": os.environ.get("PYTHONPATH", "")})
    res = analyze(out)
    print(json.dumps(res, indent=2))
    assert res["impacts"] >= 10 and res["springs_broken"] > 0 and res["elements_fractured"] > 0
    assert set(res["rss_mb"]) == {"edem_node", "debris_node", "dust_node", "render_node", "bag_recorder"}
    assert all(m["samples"] >= 30 for m in res["rss_mb"].values())
    assert res["latency_ms"]["frames"] >= 50
    assert check(res) == [], (check(res), r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0
