"""Realtime mode through the graph: paced to the wall clock, no acks; events are never
dropped (reliable keep_all), state frames may be (best effort), and the achieved real-time
factor is reported."""
import json

import pytest

from test_dsim_run import dsim

pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow]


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
