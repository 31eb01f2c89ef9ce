"""dsim: run scenes through the node graph, replay and inspect bags.

    dsim run [SCENE|FILE.yaml] [--out DIR] [--mode offline|realtime] [--frames N | --duration S]
             [--no-render] [--viz] [--domain-id D] [--slow-motion FACTOR] [--element-velocities]
    dsim play BAG [--rate R] [--loop] [--start-offset S] [--topics T ...] [--remap FROM:=TO ...]
    dsim info BAG
    dsim render BAG [--out DIR] [--scene FILE.yaml] [--png-every N] [--compare]
    dsim scenes
    dsim warm [--scene NAME] [--max-frames N]

``dsim run`` with no scene runs ``wall_ball``. It starts one process per node (the
recorder first), waits until the graph is connected, prints progress, stops cleanly and
writes into the output directory the bag (``bag/``: metadata.yaml + .mcap),
``summary.json`` and the node logs (``logs/``). ``--viz`` adds viz_node (RViz / Foxglove
markers and point clouds, outside the lockstep) and records its /viz topics.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from destruction_sim.bag.reader import BagError, BagReader
from destruction_sim.core import scene_files
from destruction_sim.core.params import ConfigError

from . import bench as bench_mod
from . import warm as warm_mod
from .errors import CliError
from .launcher import Launcher, RemoteNamespace, describe_exit
from .render_bag import cmd_render, render_params

__all__ = ["CliError", "main", "parser", "resolve_scene"]

DEFAULT_SCENE = "wall_ball"
GRAPH_NODES = ("edem_node", "debris_node", "dust_node", "render_node", "bag_recorder")
FRAME_RATE_DEFAULT = 60.0


# ----------------------------------------------------------------------------- scenes
def resolve_scene(scene: str) -> Path:
    """A built-in scene's name or a params YAML path -> its file (CliError if there is none)."""
    try:
        return Path(scene_files.resolve_scene(scene))
    except ConfigError as e:
        raise CliError(str(e)) from None


def cmd_scenes(args) -> int:
    from destruction_sim.core import scene as scene_mod  # deferred: loads the numba kernels (seconds)
    scenes = scene_mod.list_scenes()
    items = scenes.items() if isinstance(scenes, dict) else scenes
    for name, desc in items:
        print(f"{name:22s} {desc}")
    return 0


# ----------------------------------------------------------------------------- info / play
def cmd_info(args) -> int:
    try:
        info = BagReader(args.bag).info()
    except BagError as e:
        raise CliError(str(e)) from None
    print(info.format() if hasattr(info, "format") else info)
    return 0


def cmd_play(args) -> int:
    # a fresh log folder per replay (a shared one collected the logs of earlier replays)
    launcher = Launcher(Path(args.log_dir or tempfile.mkdtemp(prefix="dsim-play-")), quiet=True)
    ros_args = ["-p", f"bag:={Path(args.bag).resolve()}", "-p", f"rate:={args.rate}",
                "-p", f"loop:={str(args.loop).lower()}", "-p", f"start_offset:={args.start_offset}",
                "-p", f"delay_s:={float(args.delay)}", "-p", f"wait_for_matched:={str(args.wait_for_match).lower()}",
                "-p", f"match_timeout_s:={float(args.match_timeout)}",
                "-p", f"ack_timeout_s:={float(args.wait_for_all_acked)}"]
    if args.topics:
        ros_args += ["-p", "topics:=[" + ",".join(f"'{t}'" for t in args.topics) + "]"]
    if args.remap:
        ros_args += ["-p", "remaps:=[" + ",".join(f"'{r}'" for r in args.remap) + "]"]
    if args.lockstep:
        ros_args += ["-p", "lockstep_consumers:=[" + ",".join(f"'/{n.lstrip('/')}'" for n in args.lockstep) + "]"]
    p = launcher.add("bag_player", "bag_player", ros_args)
    p.popen.stdout = None
    try:
        while p.returncode is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        launcher.stop_all()
    sys.stdout.write(launcher.log_tail("bag_player", 40) + "\n")
    return 0 if p.returncode in (0, None) else 1


# ----------------------------------------------------------------------------- run
def check_out_dir(out: Path) -> None:
    """Refuse an unusable output directory before anything starts (nothing half-written)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".dsim-write-test"
        probe.write_bytes(b"x" * 4096)
        probe.unlink()
    except OSError as e:
        raise CliError(f"output directory {out} is not writable: {e.strerror}") from None
    free = shutil.disk_usage(out).free
    if free < 200 * 2**20:
        raise CliError(f"output directory {out} has only {free / 2**20:.0f} MiB free (need >= 200 MiB)")
    if (out / "bag").exists():
        raise CliError(f"{out / 'bag'} already exists: choose another --out (nothing is overwritten)")


def recorded_topics(nodes: list[str], raw_images: bool = False) -> list[str]:
    """Every table topic published by one of ``nodes`` (acks are control traffic: not recorded;
    the raw /render/image only when render_node publishes it: ``publish_raw``)."""
    from destruction_sim.nodes.qos import TOPICS  # deferred: rclpy takes ~1 s to import
    return [t for t, spec in TOPICS.items() if spec.publisher in nodes and (raw_images or t != "/render/image")]


def scene_render_settings(scene_file: Path) -> dict:
    """render_node's settings as the scene file sets them (defaults for the rest)."""
    from destruction_sim.messages.msg_frames import settings  # deferred: the renderer (moderngl) loads in seconds
    return settings(render_params(scene_file.read_text()))


def _add_nodes(launcher, args, paths, run, graph, where, topics):
    """Add the recorder, the consumers, viz_node (--viz) and edem_node to ``launcher``;
    paths = (scene_file, out, reports), run = (mode, frames, frame_rate), graph = (nodes,
    consumers). Returns edem_node's process (its stdout is a pipe: the progress lines)."""
    scene_file, out, reports = paths
    mode, frames, frame_rate = run
    nodes, consumers = graph
    pfile = ["--params-file", str(scene_file)]
    common = ["-p", f"mode:={mode}", "-p", "use_sim_time:=true"]
    launcher.add("bag_recorder", "bag_recorder", pfile + [
        "-p", f"output:={out / 'bag'}", "-p", f"scene_file:={scene_file}", "-p", f"stats_file:={reports / 'bag_recorder.json'}",
        "-p", "topics:=[" + ",".join(f"'{t}'" for t in topics) + "]",
        "-p", "use_sim_time:=true", "-p", f"ack:={str(mode == 'offline').lower()}"], netns=where("bag_recorder"))
    for n in nodes:
        extra = ["-p", f"report_file:={reports / (n + '.json')}"]
        if n == "render_node":
            extra += ["-p", f"video:={out / 'run.mp4'}", "-p", f"contact_sheet:={out / 'contact_sheet.png'}",
                      "-p", f"frame_rate:={frame_rate}", "-p", f"slow_motion:={float(args.slow_motion)}",
                      "-p", f"with_debris:={str('debris_node' in nodes).lower()}",
                      "-p", f"with_dust:={str('dust_node' in nodes).lower()}"]
        launcher.add(n, n, pfile + common + extra, netns=where(n))
    if args.viz:      # not a consumer: it acks nothing and its state inputs are best effort
        launcher.add("viz_node", "viz_node", pfile + [
            "-p", "use_sim_time:=true", "-p", f"report_file:={reports / 'viz_node.json'}",
            "-p", f"with_debris:={str('debris_node' in nodes).lower()}",
            "-p", f"with_dust:={str('dust_node' in nodes).lower()}"])
    edem = launcher.add("edem_node", "edem_node", pfile + [
        "-p", f"mode:={mode}", "-p", f"frames:={frames}",
        "-p", "consumers:=[" + ",".join(f"'{c}'" for c in consumers) + "]",
        "-p", f"report_file:={reports / 'edem_node.json'}", "-p", "progress:=true",
        "-p", f"publish_velocities:={str(args.element_velocities).lower()}",
        "-p", f"wait_for_subscribers:={args.wait_for_subscribers}"],
        stdout_pipe=True, netns=where("edem_node"))
    return edem


def _watch(launcher, edem, args, frames, paths, t_start, remote) -> dict:
    """Follow the run until edem_node is done, a node dies (restarted with --restart) or
    a signal comes; print progress, sample each node's memory once a second; then stop
    every node (the recorder last). paths = (out, reports). Returns {failure, sig,
    restarts, rss, t_first, codes}."""
    out, reports = paths
    interrupted = {"sig": None}

    def on_sig(signum, _f):
        interrupted["sig"] = signum

    old_int = signal.signal(signal.SIGINT, on_sig)
    old_term = signal.signal(signal.SIGTERM, on_sig)
    failure = None
    restarts: list[dict] = []
    rss: dict[str, list] = {}          # node -> [[wall s, frame, resident MiB], ...] once a second
    last_rss = 0.0
    last = {}
    buf = b""
    t_first = None
    last_print = 0.0
    last_shown = -2
    try:
        while True:
            chunk = None
            try:
                chunk = edem.popen.stdout.read()
            except (BlockingIOError, ValueError):
                pass
            if chunk:
                buf += chunk
                *lines, buf = buf.split(b"\n")
                for ln in lines:
                    s = ln.decode(errors="replace")
                    if s.startswith("PROGRESS "):
                        last = json.loads(s[9:])
                        if t_first is None and last.get("frame", -1) >= 0:
                            t_first = time.monotonic() - t_start
                    else:
                        with open(launcher.nodes["edem_node"].log_path, "a") as f:
                            f.write(s + "\n")
            now = time.monotonic()
            shown = last.get("frame", -1)
            if last and shown != last_shown and now - last_print > 0.5:
                last_print, last_shown = now, shown
                print(f"  frame {shown}/{frames}  sim {last['sim_time']:.3f} s  "
                      f"rtf {last.get('rtf', 0):.3f}  springs broken {last.get('springs_broken', 0)}  "
                      f"fractured {last.get('elements_fractured', 0)}", flush=True)
            elif now - last_print > 10.0:
                last_print = now
                what = "the first frame (building the scene, compiling kernels)" if not last else \
                    f"frame {shown + 1} (the slowest consumer holds the lockstep)"
                print(f"  ... waiting for {what}, {now - t_start:.0f} s", flush=True)
            if shown >= 1 and now - last_rss >= 1.0:
                last_rss = now
                for n, mb in launcher.rss_mb().items():
                    rss.setdefault(n, []).append([round(now - t_start, 2), shown, round(mb, 1)])
            dead = launcher.poll()
            for p in dead:
                if p.name == "edem_node" and p.returncode == 0:
                    continue
                if p.name == "viz_node":       # a viewer aid: its death does not stop the run
                    print(f"dsim: viz_node died ({describe_exit(p.returncode)}); the run goes on without it",
                          file=sys.stderr, flush=True)
                    continue
                how = f"node {p.name} died ({describe_exit(p.returncode)})"
                if args.restart and p.name in RESTARTABLE and p.restarts < args.max_restarts:
                    n = p.restarts + 1
                    print(f"dsim: {how} at frame {last.get('frame', -1)}; restarting it "
                          f"({n}/{args.max_restarts})", flush=True)
                    restarts.append({"node": p.name, "how": describe_exit(p.returncode),
                                     "after_frame": last.get("frame", -1),
                                     "wall_s": round(time.monotonic() - t_start, 3)})
                    launcher.restart(p.name, restart_args(p.name, n, out, reports))
                    continue
                failure = how
            if failure or interrupted["sig"]:
                break
            if edem.exited and edem.returncode == 0:
                break
            time.sleep(0.05)
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        codes = launcher.stop_all(keep_last=("bag_recorder",))
        if remote is not None:
            remote.close()
    return {"failure": failure, "sig": interrupted["sig"], "restarts": restarts, "rss": rss, "t_first": t_first,
            "codes": codes}


def cmd_run(args) -> int:
    scene_file = resolve_scene(args.scene)
    # Validate the scene before starting any process: a typo is reported here, in one line.
    from destruction_sim.core import scene as scene_mod  # deferred: loads the numba kernels (seconds)
    from destruction_sim.nodes.edem_node import NODE_PARAMS  # deferred: rclpy and the message types (~1 s)
    try:
        cfg = scene_mod.load_scene_file(scene_file, ignore=NODE_PARAMS)
    except (ValueError, KeyError, OSError) as e:
        raise CliError(f"{scene_file}: {e}") from None
    frame_rate = float(getattr(cfg, "frame_rate", FRAME_RATE_DEFAULT))
    if not args.slow_motion > 0:
        raise CliError(f"--slow-motion {args.slow_motion}: must be > 0 (1 = the simulated speed)")
    if not 0 <= args.wait_for_subscribers <= 1000:
        raise CliError(f"--wait-for-subscribers {args.wait_for_subscribers}: must be 0 .. 1000 (subscriptions)")
    if args.duration is not None:
        frames = max(1, int(round(args.duration * frame_rate)))
    else:
        frames = args.frames if args.frames is not None else \
            max(1, int(round(float(getattr(cfg, "duration", 2.0)) * frame_rate)))
    out = Path(args.out or f"runs/{scene_file.stem}-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    check_out_dir(out)
    env = dict(os.environ)
    if args.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(args.domain_id)
    remote = None
    if args.multi_host:
        bad = [n for n in args.multi_host if n not in GRAPH_NODES]
        if bad:
            raise CliError(f"--multi-host {', '.join(bad)}: not a node of the graph ({', '.join(GRAPH_NODES)})")
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        print("dsim: multi-host mode: discovery opened to the subnet (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET); "
              f"{', '.join(args.multi_host)} run in their own network namespace", flush=True)
        try:
            remote = RemoteNamespace.create(str(os.getpid()))
        except RuntimeError as e:
            raise CliError(str(e)) from None
    launcher = Launcher(out, env, multi_host=bool(args.multi_host))
    reports = out / "reports"
    reports.mkdir(exist_ok=True)
    mode = args.mode
    nodes = ["debris_node", "dust_node"] + ([] if args.no_render else ["render_node"])
    nodes = [n for n in nodes if n not in args.skip_node]
    consumers = ["/bag_recorder"] + [f"/{n}" for n in nodes] + [f"/{n}" for n in args.extra_consumers]

    def where(name):
        return remote.name if (remote and name in args.multi_host) else None

    print(f"dsim: scene {scene_file.stem} ({scene_file}), mode {mode}, {frames} frames "
          f"({frames / frame_rate:.2f} s sim), output {out}", flush=True)
    t_start = time.monotonic()
    topics = recorded_topics(["edem_node"] + nodes + (["viz_node"] if args.viz else []),
                             raw_images=bool(scene_render_settings(scene_file)["publish_raw"]))
    edem = _add_nodes(launcher, args, (scene_file, out, reports), (mode, frames, frame_rate), (nodes, consumers),
                      where, topics)
    os.set_blocking(edem.popen.stdout.fileno(), False)
    (out / "launch.json").write_text(json.dumps({n: p.cmd for n, p in launcher.nodes.items()}, indent=2) + "\n")

    w = _watch(launcher, edem, args, frames, (out, reports), t_start, remote)
    failure, codes = w["failure"], w["codes"]
    wall = time.monotonic() - t_start
    if failure:
        name = failure.split()[1]
        print(f"dsim: {failure}; last lines of its log ({launcher.nodes[name].log_path}):", file=sys.stderr)
        print(launcher.log_tail(name), file=sys.stderr)
    summary = build_summary(out, scene_file.stem, mode, frames, wall, w["t_first"], codes, failure,
                            w["sig"], w["restarts"], w["rss"])
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"dsim: {summary['frames']} frames, {summary['sim_time_s']:.3f} s simulated in {wall:.1f} s; "
          f"springs broken {summary['springs_broken']}, elements fractured {summary['elements_fractured']}; "
          f"bag {out / 'bag'}, summary {out / 'summary.json'}")
    if failure:
        return 1
    if w["sig"]:
        return 130
    return 0


def _read_json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


RESTARTABLE = ("debris_node", "dust_node", "render_node")   # edem and the recorder hold the run's state


def restart_args(name: str, n: int, out: Path, reports: Path) -> list[str]:
    """Parameters a restarted node gets on top of its first command: its report, video and
    contact sheet go to new files (``.restartN``), so nothing the first one wrote is lost."""
    a = ["-p", f"report_file:={reports / f'{name}.restart{n}.json'}"]
    if name == "render_node":
        a += ["-p", f"video:={out / f'run.restart{n}.mp4'}",
              "-p", f"contact_sheet:={out / f'contact_sheet.restart{n}.png'}"]
    return a


def _activity_summary(a: dict) -> dict:
    aw = a.get("awake", [])
    return {"awake_per_frame": aw, "awake_max": max(aw, default=0), "awake_mean": sum(aw) / len(aw) if aw else 0.0,
            "wakeups": sum(a.get("wakeups", [])), "sleeps": sum(a.get("sleeps", [])),
            "wakeups_per_frame": a.get("wakeups", []), "sleeps_per_frame": a.get("sleeps", [])}


def build_summary(out: Path, scene: str, mode: str, frames_asked: int, wall: float, t_first,
                  codes: dict, failure, sig, restarts: list | None = None, rss: dict | None = None) -> dict:
    edem = _read_json(out / "reports" / "edem_node.json")
    rec = _read_json(out / "reports" / "bag_recorder.json")
    debris = _read_json(out / "reports" / "debris_node.json")
    dust = _read_json(out / "reports" / "dust_node.json")
    render = _read_json(out / "reports" / "render_node.json")
    return {
        "scene": scene,
        "mode": mode,
        "frames_requested": frames_asked,
        "frames": edem.get("frames", 0),
        "elements": edem.get("elements", 0),
        "pore_springs_initial": edem.get("pore_springs_initial", 0),
        "springs_broken": edem.get("springs_broken", 0),
        "elements_fractured": edem.get("elements_fractured", 0),
        # sleeping elements (scene key sleep): per frame the awake EDEM elements, wake-ups, sleeps
        "sleep": edem.get("sleep", False),
        "activity": _activity_summary(edem.get("activity", {})),
        "edem_threads": edem.get("threads", {}),
        "debris_spawned": debris.get("debris_spawned", 0),
        "dust_mass_injected": dust.get("dust_mass_injected", debris.get("dust_mass_emitted", 0.0)),
        "sim_time_s": edem.get("sim_time_s", 0.0),
        "wall_time_s": round(wall, 3),
        "time_to_first_frame_s": None if t_first is None else round(t_first, 3),
        "realtime_factor": edem.get("realtime_factor"),
        "published": {"edem_node": edem.get("published", {}), "debris_node": debris.get("published", {}),
                      "dust_node": dust.get("published", {}), "render_node": render.get("published", {})},
        "video": render.get("video") or None,
        # 1 s simulated = slow_motion s of video (video_fps = frame_rate / every_n_frames / slow_motion)
        "video_fps": render.get("video_fps"),
        "slow_motion": render.get("slow_motion"),
        "render_ms_median": render.get("render_ms_median"),
        "viz": _read_json(out / "reports" / "viz_node.json") or None,
        "messages_recorded": rec.get("counts", {}),
        "bag_finalized": rec.get("finalized", False),
        "exit": {n: describe_exit(c) for n, c in codes.items()},
        "failure": failure,
        "interrupted_by": None if not sig else signal.Signals(sig).name,
        # --restart: each node death and restart, and (from edem_node's lockstep) the frames
        # each restarted node missed before it rejoined
        "restarts": list(restarts or []),
        "gaps": edem.get("rejoins", []),
        "impacts": edem.get("impacts", 0),
        # resident memory per node: [wall s since start, frame, MiB], once a second from frame 1 on
        "rss_mb": dict(rss or {}),
    }


# ----------------------------------------------------------------------------- main
def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="dsim", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scene through the node graph and record it")
    r.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="built-in scene name or params YAML file")
    r.add_argument("--out", help="output directory (default runs/<scene>-<time>)")
    r.add_argument("--mode", choices=("offline", "realtime"), default="offline",
                   help="offline: lockstep, nothing lost (default); realtime: paced to the wall clock")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--frames", type=int, help="frames to simulate (1/frame_rate s each)")
    g.add_argument("--duration", type=float, help="simulated seconds")
    r.add_argument("--no-render", action="store_true", help="do not start the render node")
    r.add_argument("--viz", action="store_true",
                   help="also start viz_node (/viz/elements MarkerArray, /viz/debris and /viz/dust PointCloud2 "
                        "for RViz2 / Foxglove; outside the lockstep) and record its topics")
    r.add_argument("--restart", action="store_true",
                   help="restart a debris, dust or render node that dies; it re-reads the latched data and "
                        "resumes (offline: the frames it missed are reported as gaps in summary.json)")
    r.add_argument("--max-restarts", type=int, default=3, help="restarts per node with --restart (default 3)")
    r.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the run's nodes")
    r.add_argument("--slow-motion", type=float, default=1.0, metavar="FACTOR",
                   help="run.mp4 plays 1 s of simulation in FACTOR s (default 1: the simulated speed); "
                        "written into the file's metadata and summary.json")
    r.add_argument("--element-velocities", action="store_true",
                   help="fill /edem/element_states' velocity arrays (edem_node publish_velocities; empty "
                        "by default: +2.7 MB per simulated second of a wall_ball bag)")
    r.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="frame 0 waits until N subscriptions to /edem/element_fractures from programs "
                        "outside the run have matched (edem_node wait_for_subscribers: start your "
                        "subscribers first; at most startup_timeout_s, 60 s, then the run fails)")
    r.add_argument("--multi-host", action="append", default=[], metavar="NODE",
                   help="run NODE in its own network namespace joined by a veth pair (a second host on "
                        "this machine; needs root); opens discovery to the subnet")
    r.add_argument("--skip-node", action="append", default=[], metavar="NODE",
                   help="do not start NODE (debris_node, dust_node or render_node)")
    r.add_argument("--extra-consumer", dest="extra_consumers", action="append", default=[],
                   help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_run)
    p = sub.add_parser("play", help="replay a bag into the graph (recorded timing and QoS)",
                       description="Replay a bag into the graph with its recorded timing and QoS; latched "
                                   "topics are re-latched and /clock is published from the bag's times. "
                                   "Before the first message the player waits until each topic has "
                                   "matched every subscription discovery shows (held for 0.5 s, and at "
                                   "least 5 s after it joined the graph; at most --match-timeout), so "
                                   "subscribers already running lose nothing.")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap) or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start again after the last message")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag (latched messages before it are still sent)")
    p.add_argument("--topics", nargs="*", metavar="TOPIC", help="play only these topics (default: all)")
    p.add_argument("--remap", nargs="*", metavar="FROM:=TO", help="topic renames")
    p.add_argument("--lockstep", nargs="*", metavar="NODE",
                   help="offline replay: wait for these nodes' frame acks (nothing dropped however slow)")
    p.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="wait S seconds before playing (as ros2 bag play --delay)")
    p.add_argument("--no-wait-for-match", dest="wait_for_match", action="store_false",
                   help="do not wait for the subscriptions discovery shows to match before the first "
                        "message (a subscriber already running may then lose the start of the bag)")
    p.add_argument("--match-timeout", type=float, default=10.0, metavar="S",
                   help="longest wait for that matching, then play anyway with a warning (default 10)")
    p.add_argument("--wait-for-all-acked", type=float, default=5.0, metavar="S",
                   help="at the end, wait up to S seconds for reliable subscribers to acknowledge every "
                        "message (as ros2 bag play --wait-for-all-acked, which takes ms; default 5)")
    p.add_argument("--log-dir", help="folder for the player's log (default: a fresh temporary one)")
    p.set_defaults(func=cmd_play)
    i = sub.add_parser("info", help="topics, types, counts and duration of a bag")
    i.add_argument("bag", help="bag directory or .mcap file")
    i.set_defaults(func=cmd_info)
    rr = sub.add_parser("render", help="re-render a recorded run offline from the bag alone (render.mp4, "
                                       "contact_sheet.png)")
    rr.add_argument("bag", help="bag directory (or .mcap) recorded by dsim run")
    rr.add_argument("--out", help="output directory (default: rerender/ next to the bag)")
    rr.add_argument("--scene", help="params YAML whose render_node section to use (default: the scene stored "
                                    "in the bag)")
    rr.add_argument("--png-every", type=int, default=0, metavar="N", help="also write every N-th frame as PNG")
    rr.add_argument("--compare", action="store_true",
                    help="check each image against the bag's /render/image (exit 1 if any differs)")
    rr.set_defaults(func=cmd_render)
    s = sub.add_parser("scenes", help="the built-in scenes and what they show")
    s.set_defaults(func=cmd_scenes)
    w = sub.add_parser("warm", help="compile the numba kernels into their on-disk cache (setup.sh runs it)")
    warm_mod.add_arguments(w)
    w.set_defaults(func=warm_mod.run)
    b = sub.add_parser("bench", help="benchmarks: the paper's Table 1, Yade, scaling, the graph (bench.json, bench.md)")
    bench_mod.add_arguments(b)
    b.set_defaults(func=bench_mod.run)
    return ap


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    args = parser().parse_args(argv)
    if args.cmd == "run" and args.frames is not None and args.frames < 1:
        print("dsim: --frames must be >= 1", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except CliError as e:
        print(f"dsim: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
