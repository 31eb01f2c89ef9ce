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
    e["PYTHONFAULTHANDLER"] = "1"        # a Python process killed by STOP_FN's SIGABRT logs its stacks
    return subprocess.run(netns_cmd(["bash", "-c", script]), env=e, cwd=ROOT, timeout=timeout,
                          capture_output=True, text=True)




# ``stop NAME PID`` for run_in_netns scripts: SIGINT, then at most 20 s for the process to end; one
# that does not is reported (``HUNG NAME``, its native stacks when gdb is there), aborted and
# killed, so a hang fails the test in seconds and says where, instead of eating its timeout.
# Prints ``NAME_RC=<status>``.
STOP_FN = r"""stop() {
  kill -INT "$2" 2>/dev/null
  for _ in $(seq 200); do kill -0 "$2" 2>/dev/null || break; sleep 0.1; done
  if kill -0 "$2" 2>/dev/null; then
    echo "HUNG $1: still running 20 s after SIGINT"
    if command -v gdb >/dev/null; then
      timeout 60 gdb -p "$2" -batch -ex "thread apply all bt" 2>&1 | grep -E "^(Thread|#)" | cut -c1-200 | head -120
    fi
    kill -ABRT "$2"; sleep 2; kill -KILL "$2" 2>/dev/null
  fi
  wait "$2"; echo "$1_RC=$?"
}"""
