"""Helpers for tests that run processes in a private network namespace."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def netns_cmd(cmd: list[str]) -> list[str]:
    """Wrap ``cmd`` so it runs in a new network namespace with only loopback up."""
    return ["unshare", "--net", "--", "bash", "-c", 'ip link set lo up && exec "$@"', "netns", *cmd]


def run_in_netns(script: str, timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run a bash ``script`` in a private network namespace; return the finished process."""
    e = dict(os.environ)
    e.update(env or {})
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = e.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return subprocess.run(netns_cmd(["bash", "-c", script]), env=e, cwd=ROOT, timeout=timeout,
                          capture_output=True, text=True)


