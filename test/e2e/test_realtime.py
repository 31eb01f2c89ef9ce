"""Realtime mode through the graph: paced to the wall clock, no acks; events are never
dropped (reliable keep_all), state frames may be (best effort), and the achieved real-time
factor is reported."""
import json
import sys
from pathlib import Path

import pytest

from harness import ROOT
from test_dsim_run import dsim

pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow]
HERE = Path(__file__).parent


def test_realtime_run_keeps_every_event_and_reports_the_rtf(ros_domain, tmp_path):
    out = tmp_path / "rt"
    res = dsim(["run", "wall_ball", "--mode", "realtime", "--frames", "12", "--no-render", "--out", str(out)],
               ros_domain, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "realtime" and s["frames"] == 12
    assert 0.0 < s["realtime_factor"] <= 1.05          # paced: never faster than the wall clock
    pub, rec = s["published"]["edem_node"], s["messages_recorded"]
    assert pub["/edem/spring_breaks"] > 0
    for t in ("/edem/spring_breaks", "/edem/element_fractures"):
        assert rec.get(t, 0) == pub[t], f"event topic {t}: published {pub[t]}, recorded {rec.get(t, 0)}"
    assert 0 < rec["/edem/element_states"] <= pub["/edem/element_states"]


def test_realtime_frame_0_waits_for_a_late_recorder(ros_domain, tmp_path):
    """edem_node with /bag_recorder among its consumers, another program already subscribed to
    the event topics, and the recorder started late: frame 0 (whose springs already break
    under gravity in the soak wall) waits for the recorder, so the bag has every event. The
    other subscriber is matched long before the recorder: counting matches alone let frame 0
    out (a realtime CI soak lost the events of frames 0-3)."""
    from harness import STOP_FN, run_in_netns
    bin_dir = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
    rep, stats = tmp_path / "edem.json", tmp_path / "rec.json"
    script = "\n".join([
        "set -u", STOP_FN,
        f'"{bin_dir / "edem_node"}" --ros-args --params-file "{HERE / "soak_wall.yaml"}" -p mode:=realtime '
        f'-p frames:=30 -p "consumers:=[\'/bag_recorder\']" -p report_file:={rep} > {tmp_path / "edem.log"} 2>&1 & E=$!',
        # returns at the first break, or after 12 s when frame 0 is (rightly) held
        f'"{sys.executable}" "{HERE / "count_sub.py"}" /edem/spring_breaks destruction_sim_msgs/msg/SpringBreaks 1 12',
        f'"{bin_dir / "bag_recorder"}" --ros-args -p output:={tmp_path / "bag"} -p stats_file:={stats} '
        '-p "topics:=[\'/edem/spring_breaks\',\'/edem/element_fractures\']" '
        f'> {tmp_path / "rec.log"} 2>&1 & R=$!',
        'wait $E; echo "EDEM_RC=$?"', "stop REC $R"])
    res = run_in_netns(script, timeout=300, env={"ROS_DOMAIN_ID": str(ros_domain)})
    logs = res.stdout + (tmp_path / "edem.log").read_text(errors="replace")[-3000:]
    assert "EDEM_RC=0" in res.stdout and "REC_RC=0" in res.stdout, logs
    assert "RECEIVED 0" in res.stdout, logs          # nothing went out before the recorder came
    pub, rec = json.loads(rep.read_text())["published"], json.loads(stats.read_text())["counts"]
    assert pub["/edem/spring_breaks"] > 0 and pub["/edem/element_fractures"] > 0
    for t in ("/edem/spring_breaks", "/edem/element_fractures"):
        assert rec.get(t, 0) == pub[t], (t, pub[t], rec.get(t, 0), logs)
