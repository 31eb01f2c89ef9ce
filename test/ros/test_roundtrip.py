"""Every type of destruction_sim_msgs crosses a process boundary with every field intact.

Two processes in a private network namespace (only loopback up): one publishes seeded
messages of each type (ElementStates with 100 000 elements, ~6.5 MB) and serves the
spawn service; the other rebuilds the same messages from the seed and compares field
by field, and calls the service.
"""
import sys
from pathlib import Path

import pytest

from harness import run_in_netns

HERE = Path(__file__).parent
MSG_TYPES = sorted(p.stem for p in (HERE.parents[1] / "msg_defs" / "msg").glob("*.msg"))


@pytest.mark.ros
@pytest.mark.netns
def test_every_message_type_round_trips_between_processes(ros_domain):
    peer = HERE / "roundtrip_peer.py"
    script = (f'"{sys.executable}" "{peer}" pub 100000 60 & '
              f'"{sys.executable}" "{peer}" sub 100000 60; wait')
    res = run_in_netns(script, timeout=120, env={"ROS_DOMAIN_ID": str(ros_domain)})
    lines = res.stdout.splitlines()
    assert "DONE" in lines, f"subscriber did not finish:\n{res.stdout}\n{res.stderr[-3000:]}"
    ok = {ln.split()[1] for ln in lines if ln.startswith("OK ")}
    fails = [ln for ln in lines if ln.startswith("FAIL")]
    assert not fails, "\n".join(fails)
    assert ok == set(MSG_TYPES) | {"SpawnImpactor"}, f"checked {sorted(ok)}"
