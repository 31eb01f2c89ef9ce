"""bench.json -> docs/benchmarks.md (destruction_sim.bench.report), on a synthetic result."""
import copy
import json
import subprocess
import sys

import pytest

from destruction_sim.bench import report


def row(key, fps, paper):
    return {"key": str(key), "fps": fps, "paper_fps": paper, "ratio_to_paper": fps / paper, "substeps_per_frame": 500,
            "parts_ms": {"edem": 100.0, "debris": 1.0, "dust": 2.0, "render": 3.0}, "first_call_s": 0.5}


def yade_run(case, th, ours, yade):
    return {"case": case, "threads": th, "elements": 2048, "bonds": 12000, "ours_bonds_intact_at_end": 11000,
            "yade_bonds_intact_at_end": 11100, "dt": 3.3e-5, "steps": 2000, "ours_element_steps_per_s": ours,
            "yade_element_steps_per_s": yade, "ratio": ours / yade, "repeats": 1,
            "ours_runs_element_steps_per_s": [ours], "yade_runs_element_steps_per_s": [yade]}


def edem_row(n, ns):
    return {"elements": n, "ns_per_element_step": ns, "memory_per_element_bytes": 1800.0,
            "state_bytes_per_element": 900.0, "element_steps_per_s": 1e9 / ns, "threads": 1}


@pytest.fixture
def res():
    return {
        "quick": False, "command": "dsim bench", "total_s": 1234.0, "errors": {},
        "machine": {"cpu": "Test CPU 9000", "cores": 2, "load_1min_at_start": 0.25, "date_utc": "2026-12-18 12:00:00",
                    "python": "3.11.2", "numpy": "2.4.6", "numba": "0.68.1", "numba_threads": 2,
                    "platform": "Linux-test"},
        "sections": {
            "table1": {"base": {"elements": 2048, "screen": "1280x720", "dust": 64}, "frames_timed": 5,
                       "gl_renderer": "llvmpipe", "a": [dict(row("1280x720", 4.0, 8.8), fps_previous_renderer=2.5,
                                                             parts_ms={"edem": 100.0, "debris": 1.0, "dust": 2.0,
                                                                       "render": 3.0, "render_previous": 9.5})],
                       "b": [row(128, 36.2, 11.0), row(2048, 4.1, 8.8)], "c": [row(64, 4.0, 8.8)],
                       "d": [row(2048, 5.7, 9.0)]},
            "edem_vs_yade": {"runs": [yade_run("wall_ball", 1, 5.5e6, 0.32e6), yade_run("wall_ball", 2, 9.4e6, 0.7e6)],
                             "best_vs_best": [{"case": "wall_ball", "ours_threads": 2, "ours_element_steps_per_s": 9.4e6,
                                               "yade_threads": 2, "yade_element_steps_per_s": 0.7e6,
                                               "ratio": 9.4 / 0.7}]},
            "edem": {"element_steps_per_s": {"2048": 7e6}},
            "scaling": {"edem": [edem_row(2048, 120.0), edem_row(1048576, 160.0)],
                        "debris": [{"particles": 2048, "ns_per_particle_step": 31.0, "memory_per_particle_bytes": 200.0},
                                   {"particles": 1048576, "ns_per_particle_step": 30.0,
                                    "memory_per_particle_bytes": 190.0}],
                        "edem_cost_ratio_largest_to_2k": 1.31, "edem_cost_ratios_largest_to_2k": [1.31, 1.28],
                        "edem_largest_runs": [edem_row(1048576, 160.0)], "edem_2k_runs": [edem_row(2048, 120.0)],
                        "edem_2k_drift": 1.01,
                        "dust": [{"n": 64, "cells": 64 ** 3, "step_ms": 8.2, "ns_per_cell_step": 31.3}]},
            "graph": {"elements": 2048, "screen": "640x360", "dust": 64,
                      "graph": {"frames": 30, "fps": 4.5, "ms_per_frame": 222.0},
                      "in_process": {"fps": 4.4, "ms_per_frame": 229.0}, "graph_overhead": 222.0 / 229.0 - 1.0,
                      "transport": [{"elements": 2048, "transport": "DEFAULT", "msgs_per_s": 777.0, "MB_per_s": 104.0,
                                     "message_bytes": 134000}],
                      "recorder": {"messages": 300, "bytes": 5e7, "over_s": 10.0, "messages_per_s": 30.0,
                                   "MB_per_s": 5.0}},
            "startup": {"graph": "full", "cold": {"first_frame_s": 110.0, "run_1_frame_s": 115.0},
                        "warm": {"first_frame_s": 2.4, "run_1_frame_s": 5.6}},
        }}


def test_page_says_where_when_and_how(res):
    page = report.benchmarks_page(res)
    assert page.startswith("# Benchmarks\n")
    for s in ("Test CPU 9000, 2 cores", "2026-12-18 12:00:00 UTC", "`dsim bench`", "numba 0.68.1"):
        assert s in page, s
    assert "Quick-mode" not in page and "busy" not in page
    busy = copy.deepcopy(res)
    busy["machine"]["load_1min_at_start"] = 7.8
    assert "busy with other work (load 7.8 on 2 cores" in report.benchmarks_page(busy)


def test_headline_figures_come_from_the_json(res):
    h = {a: (b, c) for a, b, c in report.headline(res)}
    assert h["Table 1 (b) fps with rendering 1280x720, by elements"][0] == "128: 36.2, 2048: 4.1"
    assert "13.4x" in h["EDEM vs Yade, same spheres, bonds, dt and steps, each at its best thread count"][0]
    assert h["EDEM cost per element-substep, 1048576 / 2048 elements (1 thread)"][0] == "x1.31"
    assert h["dust 64^3 step"] == ("8.2 ms", "10 ms at 64^3")
    assert h["node graph vs one process (640x360, 30 frames)"][0] == "222 vs 229 ms/frame (-3 %)"
    page = report.benchmarks_page(res)
    assert "| 2048 | 4.10 | 8.8 | 0.47 |" in page          # the full Table 1 (b) row follows
    assert "## Scaling" in page and "## Start-up" in page


def test_quick_errors_and_skips_are_said_not_hidden(res):
    r = copy.deepcopy(res)
    r["quick"], r["command"] = True, "dsim bench --quick"
    r["sections"]["edem_vs_yade"] = {"skipped": "yade not installed"}
    r["sections"]["graph"] = {"error": "RuntimeError: dsim run failed\ntraceback"}
    r["errors"] = {"graph": "RuntimeError: dsim run failed"}
    page = report.benchmarks_page(r)
    assert "**Quick-mode figures**" in page and "`dsim bench --quick`" in page
    assert "not run: yade not installed" in page and "ERROR: RuntimeError: dsim run failed" in page
    assert "node graph vs one process" not in page


def test_command_line_writes_the_page_and_refuses_a_bad_file(res, tmp_path):
    (tmp_path / "bench.json").write_text(json.dumps(res))
    out = tmp_path / "docs" / "benchmarks.md"
    r = subprocess.run([sys.executable, "-m", "destruction_sim.bench.report", str(tmp_path / "bench.json"),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_text() == report.benchmarks_page(res)
    (tmp_path / "bad.json").write_text('{"quick": true}')
    r = subprocess.run([sys.executable, "-m", "destruction_sim.bench.report", str(tmp_path / "bad.json"),
                        "--out", str(tmp_path / "x.md")], capture_output=True, text=True)
    assert r.returncode == 2 and "not a dsim bench result" in r.stderr and not (tmp_path / "x.md").exists()


def test_table1_shows_the_previous_renderer_beside_ours_where_it_was_measured(res):
    page = report.benchmarks_page(res)
    a = page.split("### (a) screen")[1].split("###")[0]
    b = page.split("### (b) elements, rendering")[1].split("###")[0]
    assert "previous renderer: fps / render ms" in a and "| 2.50 / 9.5 |" in a
    assert "previous renderer" not in b         # rows of an older bench.json: no such column
