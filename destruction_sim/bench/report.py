"""bench.json -> Markdown: ``bench.md`` next to it (``dsim bench`` writes it) and the
repository's ``docs/benchmarks.md``.

    python -m destruction_sim.bench.report OUT/bench.json [--out docs/benchmarks.md]

Contract
--------
``markdown(res)`` is every section of a ``dsim bench`` result in full (bench.md).
``benchmarks_page(res)`` is the page for docs/: where and how the figures were made (machine,
date, the command), the headline figures against their targets, then ``markdown(res)``'s
sections. Only the figures of the one run given: docs/ shows the latest run, git keeps the
earlier ones. A section that errored or was not run is said to be so, never filled in.
Pure Python (json only): it reads no kernels and runs nothing.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["markdown", "benchmarks_page", "headline", "main"]


def _f(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float):
        if abs(x) >= 1e5:
            return f"{x / 1e6:.{nd + 1}f} M"
        return f"{x:.{nd}f}"
    return str(x)


def _md_table1(t1) -> list:
    """Lines of the report for section 'table1': Table 1 (wall_ball frame rates against the paper's)."""
    L = []
    if "error" in t1:
        L += ["## Table 1", "", f"ERROR: {t1['error'].splitlines()[-1]}", ""]
    elif t1:
        b = t1["base"]
        L += ["## Table 1 (wall_ball, fps; a frame = 1/60 s simulated)", "",
              f"Base: {b['elements']} elements, {b['screen']}, dust {b['dust']}^3; GL {t1.get('gl_renderer', '?')}; "
              f"median of {t1['frames_timed']} frames after one warm-up frame. (d) is EDEM alone. "
              "Paper: Core 2 X6800 + GeForce 8800 GTX.", ""]
        names = {"a": "(a) screen", "b": "(b) elements, rendering", "c": "(c) dust grid", "d": "(d) elements, no rendering"}
        for tab in "abcd":
            prev = any("fps_previous_renderer" in r for r in t1[tab])
            L += [f"### {names[tab]}", "", "| row | ours fps | paper fps | ours / paper | substeps/frame | "
                  "edem ms | debris ms | dust ms | render ms | first frame s |"
                  + (" previous renderer: fps / render ms |" if prev else ""),
                  "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if prev else "")]
            for r in t1[tab]:
                p = r["parts_ms"]
                L.append(f"| {r['key']} | {r['fps']:.2f} | {r['paper_fps']} | {r['ratio_to_paper']:.2f} | "
                         f"{r['substeps_per_frame']} | {p['edem']:.0f} | {p['debris']:.1f} | {p['dust']:.1f} | "
                         f"{p['render']:.1f} | {r['first_call_s']:.2f} |"
                         + (f" {r['fps_previous_renderer']:.2f} / {p['render_previous']:.1f} |"
                            if "fps_previous_renderer" in r else (" - |" if prev else "")))
            L.append("")
            if prev:
                L += ["The previous renderer (`RenderParams.previous()`, before issue 25's fast path) drew "
                      "each of these frames too, in the same process, alternately before and after ours.", ""]
    return L


def _md_edem_vs_yade(y) -> list:
    """Lines of the report for section 'edem_vs_yade': EDEM against Yade on the same spheres."""
    L = []
    L += ["## EDEM vs Yade (same spheres, dt, substeps)", ""]
    if "skipped" in y:
        L += [f"Skipped: {y['skipped']}.", ""]
    elif "error" in y:
        L += [f"ERROR: {y['error'].splitlines()[-1]}", ""]
    elif y:
        L += ["| case | threads | elements | bonds (ours initial / ours end / yade end) | dt | steps | "
              "ours element-steps/s | yade element-steps/s | ratio |", "|---|---|---|---|---|---|---|---|---|"]
        for r in y["runs"]:
            L.append(f"| {r['case']} | {r['threads']} | {r['elements']} | {r['bonds']} / "
                     f"{r['ours_bonds_intact_at_end']} / {_f(r['yade_bonds_intact_at_end'])} | {r['dt']:.3g} | "
                     f"{r['steps']} | {_f(r['ours_element_steps_per_s'])} | {_f(r['yade_element_steps_per_s'])} | "
                     f"{r['ratio']:.1f}x |")
        L.append("")
        if y["runs"] and y["runs"][0].get("ours_runs_element_steps_per_s"):
            L += [f"Rates are medians of {y['runs'][0]['repeats']} runs each, ours and Yade's taken in turn; "
                  "the runs (M element-steps/s, ours / yade):", ""]
            for r in y["runs"]:
                o = ", ".join(f"{v / 1e6:.2f}" for v in r["ours_runs_element_steps_per_s"])
                w = ", ".join(f"{v / 1e6:.3f}" for v in r["yade_runs_element_steps_per_s"])
                L.append(f"- {r['case']}, {r['threads']} thread(s): {o} / {w}")
            L.append("")
        if y.get("best_vs_best"):
            L += ["Each code at its best thread count:", "",
                  "| case | ours element-steps/s (threads) | yade element-steps/s (threads) | ratio |",
                  "|---|---|---|---|"]
            for b in y["best_vs_best"]:
                L.append(f"| {b['case']} | {_f(b['ours_element_steps_per_s'])} ({b['ours_threads']}) | "
                         f"{_f(b['yade_element_steps_per_s'])} ({b['yade_threads']}) | {b['ratio']:.1f}x |")
            L.append("")
    return L


def _md_edem(e) -> list:
    """Lines of the report for section 'edem': the one-line EDEM rate of the standing wall."""
    L = []
    if "element_steps_per_s" in e:
        L += [f"EDEM, standing 2048-element wall, 1 thread: {_f(e['element_steps_per_s']['2048'])} "
              "element-substeps/s.", ""]
    return L


def _md_scaling(sc) -> list:
    """Lines of the report for section 'scaling': cost per element-substep and memory by size; dust grid steps."""
    L = []
    L += ["## Scaling", ""]
    if "error" in sc:
        L += [f"ERROR: {sc['error'].splitlines()[-1]}", ""]
    elif sc:
        L += ["| elements | EDEM ns/element-substep | EDEM B/element (peak RSS) | EDEM state B/element | "
              "debris ns/particle-step | debris B/particle (peak RSS) |", "|---|---|---|---|---|---|"]
        for a, b in zip(sc["edem"], sc["debris"]):
            L.append(f"| {a['elements']} | {a['ns_per_element_step']:.1f} | {a['memory_per_element_bytes']:.0f} | "
                     f"{a['state_bytes_per_element']:.0f} | {b['ns_per_particle_step']:.1f} | "
                     f"{b['memory_per_particle_bytes']:.0f} |")
        L += ["", f"EDEM cost per element-substep, largest / 2k: {sc['edem_cost_ratio_largest_to_2k']:.2f}, "
              "the median over the largest size's runs, each against the mean of the 2048 runs just before "
              "and after it (runs in order: 2048, the sizes, then 2048 and the largest in turn; ratios "
              + ", ".join(f"{x:.2f}" for x in sc["edem_cost_ratios_largest_to_2k"]) + "; ns/element-substep, "
              "largest: " + ", ".join(f"{x['ns_per_element_step']:.1f}" for x in sc["edem_largest_runs"])
              + "; 2048: " + ", ".join(f"{x['ns_per_element_step']:.1f}" for x in sc["edem_2k_runs"])
              + f"; 2048 after the sizes / before = {sc['edem_2k_drift']:.2f})", "",
              "| dust grid (default parameters, detail on; numba threads: all) | ms/step | ns/cell-step |", "|---|---|---|"]
        L += [f"| {d['n']}^3 | {d['step_ms']:.1f} | {d['ns_per_cell_step']:.1f} |" for d in sc["dust"]]
        L.append("")
    return L


def _md_graph(g) -> list:
    """Lines of the report for section 'graph': the node graph against one process; transport and recorder rates."""
    L = []
    L += ["## Node graph vs in-process (wall_ball)", ""]
    if "error" in g:
        L += [f"ERROR: {g['error'].splitlines()[-1]}", ""]
    elif g:
        L += [f"{g['elements']} elements, {g['screen']}, dust {g['dust']}^3, {g['graph']['frames']} frames.", "",
              "| | fps | ms/frame |", "|---|---|---|",
              f"| in one process | {g['in_process']['fps']:.2f} | {g['in_process']['ms_per_frame']:.0f} |",
              f"| node graph (dsim run) | {g['graph']['fps']:.2f} | {g['graph']['ms_per_frame']:.0f} |",
              f"| overhead | {100 * g['graph_overhead']:+.0f} % | |", "",
              "| ElementStates | transport | msg/s | MB/s | MB/msg |", "|---|---|---|---|---|"]
        L += [f"| {t['elements']} | {t['transport']} | {t['msgs_per_s']:.0f} | {t['MB_per_s']:.1f} | "
              f"{t['message_bytes'] / 1e6:.2f} |" for t in g["transport"]]
        r = g["recorder"]
        L += ["", f"Recorder: {r['messages']} messages, {r['bytes'] / 1e6:.1f} MB in {r['over_s']:.1f} s: "
              f"{r['messages_per_s']:.1f} msg/s, {r['MB_per_s']:.2f} MB/s (what the graph produced; not its limit).", ""]
    return L


def _md_startup(s) -> list:
    """Lines of the report for section 'startup': start-up with a cold and a warm numba cache."""
    L = []
    L += ["## Start-up (`dsim run wall_ball --frames 1`)", ""]
    if "error" in s:
        L += [f"ERROR: {s['error'].splitlines()[-1]}", ""]
    elif s:
        L += [f"Graph: {s['graph']}.", "", "| numba cache | to first frame s | 1-frame run s |", "|---|---|---|",
              f"| cold (empty) | {s['cold']['first_frame_s']:.1f} | {s['cold']['run_1_frame_s']:.1f} |",
              f"| warm | {s['warm']['first_frame_s']:.1f} | {s['warm']['run_1_frame_s']:.1f} |", ""]
    return L


def _md_activity(a) -> list:
    """Lines of the report for section 'activity': sleeping elements against full integration."""
    L = []
    if "error" in a:
        L += ["## Cost that follows activity (sleeping elements)", "", f"ERROR: {a['error'].splitlines()[-1]}", ""]
    elif a:
        L += ["## Cost that follows activity (sleeping elements)", "",
              f"A row of wall_ball walls hit by the ball at the first; EDEM alone, {a['threads']} thread(s); "
              "sleeping on against full integration, in the same process (the rows' sleeping frames "
              "alternated, so their ratio is paired). Frame times in ms (frame 1, which builds the lists, "
              "left out).", "",
              "| walls | elements | awake (mean) | sleep mean / p99 / worst | reference mean | speed-up |",
              "|---|---|---|---|---|---|"]
        for c in a["cases"]:
            sl, rf = c.get("sleep", {}), c.get("reference", {})
            L.append(f"| {c['tiles']} | {sl.get('elements', 0)} | {sl.get('awake_mean', 0):.0f} | "
                     f"{sl.get('mean_ms', 0):.0f} / {sl.get('p99_ms', 0):.0f} / {sl.get('worst_ms', 0):.0f} | "
                     f"{rf.get('mean_ms', 0):.0f} | {c.get('speedup', 0):.2f} |")
        if "scale_ratio" in a:
            worst = f", worst frames {a['scale_ratio_worst']:.2f}" if "scale_ratio_worst" in a else ""
            L += ["", f"Largest row / one wall, frame time with sleeping: {a['scale_ratio']:.2f}{worst} "
                      f"(awake {a['scale_awake'][0]:.0f} vs {a['scale_awake'][1]:.0f}; target: within 3x)."]
        for name, r in a.get("scenes", {}).items():
            L += ["", f"{name}: sleeping {r['sleep']['mean_ms']:.0f} ms / frame (awake {r['sleep']['awake_mean']:.0f}), "
                      f"reference {r['reference']['mean_ms']:.0f} ms: x{r['speedup']:.2f}"]
        L.append("")
    return L


def _md_outcome(o) -> list:
    """Lines of the report for section 'outcome': the destruction outcome ensembles."""
    L = []
    if "error" in o:
        L += ["## Destruction outcome", "", f"ERROR: {o['error'].splitlines()[-1]}", ""]
    elif o:
        L += [f"## Destruction outcome ({o['scene']}, {o['runs']} perturbed runs of {o['duration_s']:g} s)", ""]
        for name, v in o["variants"].items():
            L += [f"Reference vs {name}: {'pass' if v['passed'] else 'FAIL'}", "",
                  "| metric | reference | variant | test | result |", "|---|---|---|---|---|"]
            for r in v["rows"]:
                test = f"|d| <= {r['tolerance']:.3g}" if r["kind"] == "scalar" else f"KS p = {r['statistic']:.3f}"
                L.append(f"| {r['metric']} | {r['ref_mean']:.4g} +- {r['ref_std']:.3g} | "
                         f"{r['var_mean']:.4g} +- {r['var_std']:.3g} | {test} | {'pass' if r['passed'] else 'FAIL'} |")
            L.append("")
    return L

def markdown(res):
    """bench.json (res) as the markdown report: machine line, then one part per section."""
    m = res["machine"]
    L = [f"# dsim bench{' (--quick: harness check, not a measurement)' if res['quick'] else ''}", "",
         f"Machine: {m['cpu']}, {m['cores']} cores (load {m['load_1min_at_start']:.2f} at start), "
         f"{m['date_utc']} UTC; numpy {m['numpy']}, numba {m['numba']}; total {res['total_s']:.0f} s.", ""]
    L += _md_table1(res["sections"].get("table1", {}))
    L += _md_edem_vs_yade(res["sections"].get("edem_vs_yade", {}))
    L += _md_edem(res["sections"].get("edem", {}))
    L += _md_scaling(res["sections"].get("scaling", {}))
    L += _md_graph(res["sections"].get("graph", {}))
    L += _md_startup(res["sections"].get("startup", {}))
    L += _md_activity(res["sections"].get("activity", {}))
    L += _md_outcome(res["sections"].get("outcome", {}))
    if res["errors"]:
        L += ["## Errors", ""] + [f"- {k}: {v}" for k, v in res["errors"].items()] + [""]
    return "\n".join(L)


def _row(tab: list, key) -> dict | None:
    return next((r for r in tab if str(r.get("key")) == str(key)), None)


def headline(res: dict) -> list[tuple[str, str, str]]:
    """(what, figure, target) for each headline figure present in ``res``."""
    s = res.get("sections", {})
    rows = []
    t1 = s.get("table1", {})
    if "b" in t1:
        figs = ", ".join(f"{r['key']}: {r['fps']:.1f}" for r in t1["b"])
        big = _row(t1["b"], 2048)
        rows.append((f"Table 1 (b) fps with rendering {t1['base']['screen']}, by elements", figs,
                     "paper 8.8 fps at 2048" + ("" if big is None else f" (ours / paper {big['ratio_to_paper']:.2f})")))
    if "d" in t1:
        figs = ", ".join(f"{r['key']}: {r['fps']:.1f}" for r in t1["d"])
        rows.append(("Table 1 (d) fps, EDEM alone, by elements", figs, "10x the paper's (320 .. 9 fps)"))
    y = s.get("edem_vs_yade", {})
    if y.get("best_vs_best"):
        figs = "; ".join(f"{b['case']} {b['ratio']:.1f}x ({_f(b['ours_element_steps_per_s'])} vs "
                         f"{_f(b['yade_element_steps_per_s'])} element-steps/s)" for b in y["best_vs_best"])
        rows.append(("EDEM vs Yade, same spheres, bonds, dt and steps, each at its best thread count", figs, "10x"))
    elif "skipped" in y:
        rows.append(("EDEM vs Yade", f"not run: {y['skipped']}", "10x"))
    sc = s.get("scaling", {})
    if "edem_cost_ratio_largest_to_2k" in sc:
        n = sc["edem"][-1]["elements"]
        rows.append((f"EDEM cost per element-substep, {n} / 2048 elements (1 thread)",
                     f"x{sc['edem_cost_ratio_largest_to_2k']:.2f}", "x1.5 at 1M"))
    for d in sc.get("dust", []):
        rows.append((f"dust {d['n']}^3 step", f"{d['step_ms']:.1f} ms", "10 ms at 64^3" if d["n"] == 64 else "-"))
    g = s.get("graph", {})
    if "graph_overhead" in g:
        rows.append((f"node graph vs one process ({g['screen']}, {g['graph']['frames']} frames)",
                     f"{g['graph']['ms_per_frame']:.0f} vs {g['in_process']['ms_per_frame']:.0f} ms/frame "
                     f"({100 * g['graph_overhead']:+.0f} %)", "<= +15 %"))
    st = s.get("startup", {})
    if "warm" in st:
        rows.append(("start-up, `dsim run wall_ball --frames 1`, warm numba cache",
                     f"first frame {st['warm']['first_frame_s']:.1f} s (cold {st['cold']['first_frame_s']:.1f} s)",
                     "5 s to the first frame"))
    for k, v in res.get("errors", {}).items():
        rows.append((f"section {k}", f"ERROR: {v}", "-"))
    return rows


def benchmarks_page(res: dict) -> str:
    m = res["machine"]
    cmd = res.get("command", "dsim bench --quick" if res.get("quick") else "dsim bench")
    L = ["# Benchmarks", ""]
    if res.get("quick"):
        L += ["**Quick-mode figures** (`--quick`: every section at its smallest size, a check of the "
              "harness rather than a measurement; a full `dsim bench` gives the figures to quote).", ""]
    L += ["Generated by `python -m destruction_sim.bench.report bench.json` from the `bench.json` of one run; "
          "this page holds that run's figures only (earlier runs are in git's history).", "",
          f"* Command: `{cmd}` ({res.get('total_s', 0):.0f} s)",
          f"* Date: {m['date_utc']} UTC",
          f"* Machine: {m['cpu']}, {m['cores']} cores, load {m['load_1min_at_start']:.2f} at start; "
          f"{m.get('platform', '?')}",
          f"* Software: Python {m.get('python', '?')}, numpy {m['numpy']}, numba {m['numba']} "
          f"({m.get('numba_threads', '?')} threads)", ""]
    if m["load_1min_at_start"] > 0.5 * m["cores"]:
        L += [f"The machine was busy with other work (load {m['load_1min_at_start']:.1f} on {m['cores']} cores at "
              "the start): these figures are slower, and noisier, than an idle machine's.", ""]
    sub = next((r["substeps_per_frame"] for r in res["sections"].get("table1", {}).get("a", [])), None)
    L += [f"A frame is 1/60 s simulated{f' ({sub} EDEM substeps for wall_ball)' if sub else ''}. The node graph "
          "and the benchmarks' in-process loop run the same coupling (`core.coupling`).", "",
          "## Headline figures", "", "| what | figure | target |", "|---|---|---|"]
    L += [f"| {a} | {b} | {c} |" for a, b, c in headline(res)]
    detail = markdown(res).split("\n")
    # markdown()'s own title and machine line are above; its sections follow as they are
    first = next((i for i, ln in enumerate(detail) if ln.startswith("## ")), len(detail))
    L += [""] + detail[first:]
    return "\n".join(L).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m destruction_sim.bench.report", description=__doc__.split("\n\n")[0])
    ap.add_argument("bench_json", help="bench.json written by dsim bench")
    ap.add_argument("--out", default="docs/benchmarks.md", help="page to write (default docs/benchmarks.md)")
    a = ap.parse_args(argv)
    try:
        res = json.loads(Path(a.bench_json).read_text())
        page = benchmarks_page(res)
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"report: {a.bench_json}: not a dsim bench result ({type(e).__name__}: {e})", file=sys.stderr)
        return 2
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(page)
    print(f"report: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
