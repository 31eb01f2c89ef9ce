"""`dsim bench --quick` (destruction_sim/bench/suite.py) produces every key of bench.json with
sane values: positive and finite; no section errored. No timing thresholds: the figures of a
shared test machine mean nothing; this checks the harness. Runs in a private network
namespace because the graph and start-up sections start nodes."""
import json
import math
import os
import shutil
import statistics
import sys

import pytest

from harness import ROOT, run_in_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow, pytest.mark.bench]


def positive(d, path):
    """The value at dotted ``path`` of ``d``: must be a positive finite number."""
    x = d
    for k in path.split("."):
        assert isinstance(x, dict) and k in x, f"missing {path} (at {k!r})"
        x = x[k]
    assert isinstance(x, (int, float)) and not isinstance(x, bool), f"{path} = {x!r} is not a number"
    assert math.isfinite(x) and x > 0, f"{path} = {x!r} is not positive and finite"
    return x


def all_finite(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            all_finite(v, f"{path}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            all_finite(v, f"{path}[{i}]")
    elif isinstance(x, float):
        assert math.isfinite(x), f"{path} = {x!r}"


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    from conftest import next_domain_id
    out = tmp_path_factory.mktemp("bench")
    res = run_in_netns(f"'{sys.executable}' -m destruction_sim.cli.bench --quick --out '{out}'", timeout=600,
                       env={"ROS_DOMAIN_ID": str(next_domain_id())})
    assert (out / "bench.json").exists(), f"no bench.json:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return json.loads((out / "bench.json").read_text()), (out / "bench.md").read_text(), res


def test_no_section_failed(bench):
    d, _, res = bench
    for name, sec in d["sections"].items():
        assert "error" not in sec, f"section {name} failed:\n{sec['error']}"
    assert d["errors"] == {}
    assert res.returncode == 0, res.stderr[-3000:]


def test_machine(bench):
    d, _, _ = bench
    m = d["machine"]
    assert m["cpu"] and m["date_utc"]
    positive(d, "machine.cores")
    assert d["quick"] is True


def test_table1(bench):
    d, md, _ = bench
    t = d["sections"]["table1"]
    for tab in "abcd":
        assert t[tab], tab
        for r in t[tab]:
            for k in ("fps", "ms_per_frame", "paper_fps", "ratio_to_paper", "substeps_per_frame", "dt",
                      "first_call_s", "elements"):
                positive(r, k)
            for part in ("edem",) + (("dust", "render") if tab != "d" else ()):
                positive(r["parts_ms"], part)
            if tab != "d":       # the previous renderer drew the same frames
                positive(r, "fps_previous_renderer")
                positive(r["parts_ms"], "render_previous")
            else:
                assert "fps_previous_renderer" not in r
    assert "Table 1" in md and "paper fps" in md and "substeps/frame" in md and "previous renderer: fps" in md


def test_edem_vs_yade(bench):
    d, md, _ = bench
    y = d["sections"]["edem_vs_yade"]
    if shutil.which("yade") is None:
        assert y.get("skipped") == "yade not installed" and "Skipped" in md
    else:
        for k in ("ours_element_steps_per_s", "yade_element_steps_per_s", "ratio", "threads", "elements",
                  "bonds", "dt"):
            positive(y, k)
        assert abs(y["ratio"] - y["ours_element_steps_per_s"] / y["yade_element_steps_per_s"]) < 1e-9 * y["ratio"]
        assert "EDEM vs Yade" in md
        for r in y["runs"]:     # the runs behind each median, ours and Yade's taken in turn
            o, w = r["ours_runs_element_steps_per_s"], r["yade_runs_element_steps_per_s"]
            assert len(o) == len(w) == r["repeats"]
            assert r["ours_element_steps_per_s"] == statistics.median(o)
            assert r["yade_element_steps_per_s"] == statistics.median(w)
        assert "taken in turn" in md
        for b in y["best_vs_best"]:
            assert b["ours_element_steps_per_s"] == max(r["ours_element_steps_per_s"] for r in y["runs"]
                                                        if r["case"] == b["case"])
            positive(b, "ratio")
        assert "best thread count" in md
    positive(d, "sections.edem.element_steps_per_s.2048")


def test_scaling(bench):
    d, _, _ = bench
    s = d["sections"]["scaling"]
    assert [e["elements"] for e in s["edem"]][0] == 2048 and len(s["edem"]) >= 2
    for e in s["edem"]:
        for k in ("element_steps_per_s", "ns_per_element_step", "memory_per_element_bytes",
                  "state_bytes_per_element", "first_call_s"):
            positive(e, k)
    for e in s["debris"]:
        for k in ("ns_per_particle_step", "memory_per_particle_bytes", "step_ms"):
            positive(e, k)
    assert s["dust"]
    for e in s["dust"]:
        positive(e, "step_ms")
    positive(s, "edem_cost_ratio_largest_to_2k")
    positive(s, "edem_2k_drift")
    assert s["edem_2k_again"]["elements"] == 2048
    # the largest size and 2048 in turn: each largest run against the 2048 runs either side
    big, k2 = s["edem_largest_runs"], s["edem_2k_runs"]
    assert big[0] == s["edem"][-1] and k2[0] == s["edem"][0] and k2[1] == s["edem_2k_again"]
    assert len(k2) == len(big) + 1 >= 3 and {e["elements"] for e in k2} == {2048}
    assert {e["elements"] for e in big} == {s["edem"][-1]["elements"]}
    want = [x["ns_per_element_step"] / (0.5 * (a["ns_per_element_step"] + b["ns_per_element_step"]))
            for x, a, b in zip(big, k2, k2[1:])]
    assert all(math.isclose(x, y) for x, y in zip(s["edem_cost_ratios_largest_to_2k"], want, strict=True))
    assert math.isclose(s["edem_cost_ratio_largest_to_2k"], statistics.median(want))


def test_graph(bench):
    d, _, _ = bench
    g = d["sections"]["graph"]
    for k in ("in_process.fps", "in_process.ms_per_frame", "graph.fps", "graph.ms_per_frame",
              "recorder.messages_per_s", "recorder.MB_per_s"):
        positive(g, k)
    assert math.isfinite(g["graph_overhead"])
    assert {t["elements"] for t in g["transport"]} == {2048, 100000}
    for t in g["transport"]:
        positive(t, "msgs_per_s")
        positive(t, "MB_per_s")


def test_startup(bench):
    d, md, _ = bench
    s = d["sections"]["startup"]
    for kind in ("cold", "warm"):
        positive(s, f"{kind}.first_frame_s")
        positive(s, f"{kind}.run_1_frame_s")
    assert "Start-up" in md


def test_everything_finite(bench):
    all_finite(bench[0])


def test_outcome_section(tmp_path):
    """`dsim bench --quick --only outcome`: the reference and half-dt ensembles of wall_ball
    judged metric by metric, in bench.json and as a table in bench.md."""
    res = run_in_netns(f"'{sys.executable}' -m destruction_sim.cli.bench --quick --only outcome --out '{tmp_path}'",
                       timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    d = json.loads((tmp_path / "bench.json").read_text())
    o = d["sections"]["outcome"]
    rows = o["variants"]["half_dt"]["rows"]
    metrics = {r["metric"] for r in rows}
    assert {"springs_broken", "elements_fractured", "hole_area", "fragment_masses"} <= metrics, metrics
    assert all(r["ref_std"] >= 0 and math.isfinite(r["ref_mean"]) for r in rows)
    assert "reference vs half_dt" in res.stdout
    md = (tmp_path / "bench.md").read_text()
    assert "## Destruction outcome (wall_ball, 2 perturbed runs" in md and "| springs_broken |" in md


def test_activity(bench):
    """Sleeping elements against the reference in the same run, both loops timed per case."""
    d, md, _ = bench
    a = d["sections"]["activity"]
    assert [c["tiles"] for c in a["cases"]] == [1, 4]
    for c in a["cases"]:
        for loop in ("sleep", "reference"):
            positive(c, f"{loop}.mean_ms")
            positive(c, f"{loop}.worst_ms")
        positive(c, "speedup")
        assert c["sleep"]["awake_mean"] <= c["sleep"]["elements"]
    positive(a, "scale_ratio")
    positive(a, "scale_ratio_worst")
    assert "Cost that follows activity" in md
