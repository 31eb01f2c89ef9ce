"""bench_render --topic-rates: MB per simulated second of a bag, charged the way the recorder
stores it (a chunk per frame), against the file itself."""
from __future__ import annotations

import os

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage

from destruction_sim.bag.writer import BagWriter
from destruction_sim.bench.bench_render import topic_rates
from destruction_sim.messages import conversions as cv
from destruction_sim_msgs.msg import ElementStates

FRAMES, N = 30, 500


def _bag(path, frames=FRAMES, with_states=True):
    rng = np.random.default_rng(3)
    blob = rng.integers(0, 256, 40_000, dtype=np.uint8)      # one incompressible "JPEG", repeated
    with BagWriter(path, chunk_size=768 * 1024, flush_interval_s=0) as w:
        if with_states:
            w.add_topic("/edem/element_states", "destruction_sim_msgs/msg/ElementStates")
        w.add_topic("/render/image/compressed", "sensor_msgs/msg/CompressedImage")
        for k in range(frames):
            t = 1_000_000_000 + k * 16_666_667
            if with_states:
                m = ElementStates(frame=k, count=N)
                cv.put(m, "ids", np.arange(N))
                cv.put(m, "positions", rng.random((N, 3)))
                cv.put(m, "orientations", rng.random((N, 4)))
                w.write("/edem/element_states", serialize_message(m), t)
                w.flush()                                   # the recorder's flush before its ack
            img = CompressedImage(format="rgb8; jpeg compressed bgr8")
            cv.put(img, "data", blob)
            w.write("/render/image/compressed", serialize_message(img), t + 1)


def test_topics_as_recorded_add_up_to_the_file(tmp_path):
    _bag(tmp_path / "bag")
    res = topic_rates(tmp_path / "bag")
    assert res["sim_s"] == pytest.approx(FRAMES / 60.0)          # no scene stored: 60 Hz
    size = sum(os.path.getsize(p) for p in (tmp_path / "bag").glob("*.mcap"))
    assert res["file_MB_per_s"] == pytest.approx(size / res["sim_s"] / 1e6)
    total = sum(r["zstd_MB_per_s"] for r in res["topics"])
    assert 0.9 * res["file_MB_per_s"] < total <= res["file_MB_per_s"]
    # the same image every frame still costs its full size: each frame is its own chunk (compressing
    # the topic over many frames, as this bench did before, charged it ~1/20 of that)
    img = next(r for r in res["topics"] if r["topic"] == "/render/image/compressed")
    assert img["zstd_MB_per_s"] > 0.95 * 40_000 / (1 / 60.0) / 1e6


def test_fields_of_the_per_frame_types(tmp_path):
    _bag(tmp_path / "bag")
    res = topic_rates(tmp_path / "bag", frame_rate=30.0)
    f = {r["field"]: r for r in res["fields"] if r["topic"] == "/edem/element_states"}
    sim_s = FRAMES / 30.0
    assert f["positions"]["raw_MB_per_s"] == pytest.approx(FRAMES * N * 12 / sim_s / 1e6)
    assert f["orientations"]["raw_MB_per_s"] == pytest.approx(FRAMES * N * 16 / sim_s / 1e6)
    assert f["radii"]["raw_MB_per_s"] == 0
    assert f["ids"]["zstd_MB_per_s"] < 0.8 * f["ids"]["raw_MB_per_s"]     # 0..N-1 compresses
    assert f["positions"]["zstd_MB_per_s"] > 0.8 * f["positions"]["raw_MB_per_s"]   # random floats do not


def test_a_bag_without_frames_is_refused_by_name(tmp_path):
    _bag(tmp_path / "bag", with_states=False)
    with pytest.raises(ValueError, match="no /edem/element_states"):
        topic_rates(tmp_path / "bag")
    _bag(tmp_path / "bag2")
    with pytest.raises(ValueError, match="frame_rate must be > 0"):
        topic_rates(tmp_path / "bag2", frame_rate=0)
