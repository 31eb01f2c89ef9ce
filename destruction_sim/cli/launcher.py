"""Process launcher: one OS process per node, supervised (our stand-in for ros2 launch).

Contract
--------
``Launcher(out_dir, env)`` starts nodes with ``add(name, executable, ros_args)``: each is
the installed console script ``lib/destruction_sim/<executable>`` (what ``ros2 run``
starts), with ``--ros-args -r __node:=<name> ...``, its stdout and stderr in
``out_dir/logs/<name>.log``. ``poll()`` returns the nodes that exited since the last
call; ``stop_all()`` sends SIGINT, then SIGTERM, then SIGKILL after grace periods, in
reverse start order (the recorder, started first, stops last and finalizes the bag).

Environment: every child gets the caller's environment with discovery pinned to
loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless ``multi_host`` is set,
and the ros-wheels bootstrap marker, so Python does not re-execute itself at start.

A node may also run in another network namespace (``netns=NAME``: ``ip netns exec``),
for the multi-host mode.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ament_index_python.packages import get_package_prefix

__all__ = ["Launcher", "NodeProcess", "executable_path", "describe_exit"]


def executable_path(name: str) -> list[str]:
    """Command that starts console script ``name`` of destruction_sim, as ros2 run would."""
    try:
        exe = Path(get_package_prefix("destruction_sim")) / "lib" / "destruction_sim" / name
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    except Exception:  # noqa: BLE001 - not installed through colcon: fall back to -m
        pass
    return [sys.executable, "-m", f"destruction_sim.nodes.{name}"]


def describe_exit(rc: int | None) -> str:
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            return f"killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit status {rc}"


@dataclass
class NodeProcess:
    name: str
    cmd: list[str]
    log_path: Path
    popen: subprocess.Popen | None = None
    started_at: float = 0.0
    exited: bool = False
    restarts: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()


class Launcher:
    def __init__(self, out_dir: Path, env: dict | None = None, multi_host: bool = False,
                 quiet: bool = False):
        self.out_dir = Path(out_dir)
        self.log_dir = self.out_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        if not multi_host:
            self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        # Several numba-parallel processes share the cores: OpenMP threads that spin while
        # idle starve the others (measured: wall_ball through the graph 4.5 s/frame with the
        # default wait policy, 1 s/frame with PASSIVE, same machine and load).
        self.env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        self.nodes: dict[str, NodeProcess] = {}
        self.quiet = quiet

    def add(self, name: str, executable: str, ros_args: list[str] | None = None,
            netns: str | None = None, stdout_pipe: bool = False) -> NodeProcess:
        cmd = executable_path(executable) + ["--ros-args", "-r", f"__node:={name}"] + list(ros_args or [])
        if netns:
            cmd = ["ip", "netns", "exec", netns] + cmd
        np_ = NodeProcess(name, cmd, self.log_dir / f"{name}.log", extra={"pipe": stdout_pipe})
        self.nodes[name] = np_
        self._spawn(np_)
        return np_

    def _spawn(self, p: NodeProcess) -> None:
        log = open(p.log_path, "ab")
        out = subprocess.PIPE if p.extra.get("pipe") else log
        p.popen = subprocess.Popen(p.cmd, env=self.env, stdout=out, stderr=log,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
        p.started_at = time.monotonic()
        p.exited = False
        log.close()

    def restart(self, name: str, extra_args: list[str] | None = None) -> NodeProcess:
        """Start node ``name`` again with its first command plus ``extra_args`` (later -p
        values override earlier ones); its log continues in the same file."""
        p = self.nodes[name]
        base = p.extra.setdefault("base_cmd", list(p.cmd))
        p.restarts += 1
        p.cmd = base + list(extra_args or [])
        with open(p.log_path, "a") as f:
            f.write(f"\n---- restart {p.restarts} ----\n")
        self._spawn(p)
        return p

    def poll(self) -> list[NodeProcess]:
        """Nodes that exited since the last call."""
        out = []
        for p in self.nodes.values():
            if not p.exited and p.returncode is not None:
                p.exited = True
                out.append(p)
        return out

    def rss_mb(self) -> dict[str, float]:
        """Resident memory of each running node process, MiB (from /proc; Linux)."""
        out = {}
        for n, p in self.nodes.items():
            if p.popen is None or p.returncode is not None:
                continue
            try:
                with open(f"/proc/{p.popen.pid}/status") as f:
                    for line in f:
                        if line.startswith("VmRSS:"):
                            out[n] = int(line.split()[1]) / 1024.0
                            break
            except OSError:
                pass
        return out

    def running(self) -> list[str]:
        return [n for n, p in self.nodes.items() if p.returncode is None]

    def log_tail(self, name: str, lines: int = 15) -> str:
        try:
            text = self.nodes[name].log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])

    def stop(self, name: str, grace_s: float = 10.0) -> int | None:
        p = self.nodes[name]
        for sig, wait in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if p.returncode is not None:
                break
            try:
                p.popen.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                p.popen.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        return p.returncode

    def stop_all(self, grace_s: float = 10.0, keep_last: tuple[str, ...] = ()) -> dict[str, int | None]:
        """Stop every node (reverse start order; ``keep_last`` names stop after the rest)."""
        order = [n for n in reversed(list(self.nodes)) if n not in keep_last] + list(keep_last)
        return {n: self.stop(n, grace_s) for n in order if n in self.nodes}


class RemoteNamespace:
    """A network namespace joined to this one by a veth pair: a second "host" on this machine.

    ``RemoteNamespace.create(tag)`` runs (as root, iproute2): ``ip netns add dsim-<tag>``, a
    veth pair ``dsh<tag>`` (here, 10.213.<k>.1/30) <-> ``dsr<tag>`` (there, .2/30), links
    up, ``lo`` up there. Nodes started with ``netns=ns.name`` run there; with
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` on both sides DDS discovers across the pair.
    ``close()`` deletes the namespace (the veth pair goes with it).
    """

    def __init__(self, name: str, host_if: str, host_addr: str, remote_addr: str):
        self.name, self.host_if, self.host_addr, self.remote_addr = name, host_if, host_addr, remote_addr

    @classmethod
    def create(cls, tag: str) -> "RemoteNamespace":
        k = 1 + (abs(hash(tag)) % 250)
        name, hif, rif = f"dsim-{tag}", f"dsh{tag}"[:15], f"dsr{tag}"[:15]
        host, remote = f"10.213.{k}.1", f"10.213.{k}.2"
        cmds = [["ip", "netns", "add", name],
                ["ip", "link", "add", hif, "type", "veth", "peer", "name", rif],
                ["ip", "link", "set", rif, "netns", name],
                ["ip", "addr", "add", f"{host}/30", "dev", hif],
                ["ip", "link", "set", hif, "up", "multicast", "on"],
                ["ip", "netns", "exec", name, "ip", "addr", "add", f"{remote}/30", "dev", rif],
                ["ip", "netns", "exec", name, "ip", "link", "set", rif, "up", "multicast", "on"],
                ["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"]]
        ns = cls(name, hif, host, remote)
        for c in cmds:
            r = subprocess.run(c, capture_output=True, text=True)
            if r.returncode != 0:
                ns.close()
                raise RuntimeError(f"multi-host setup failed at '{' '.join(c)}': {r.stderr.strip()} "
                                   "(needs root and iproute2; inside a container run it in `unshare -n -m` "
                                   "with a tmpfs on /run)")
        return ns

    def close(self) -> None:
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True)
