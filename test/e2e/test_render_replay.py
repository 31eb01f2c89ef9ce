"""Issue 6: a bag replayed through render_node gives the same images as the live run.

A short `dsim run` of the small wall scene records every input of render_node and the
images it drew live (/render/image/compressed, JPEG). `dsim play --lockstep render_node` then plays the
inputs only (not the recorded images) into a fresh render_node with the scene's
parameters (the player waits for its READY and its subscriptions before the first
message, then holds each frame for its ack); a recorder takes the images it publishes.
Every live frame must come back, byte for byte (same messages, same drawing code:
messages/msg_frames.Drawer, same llvmpipe, same JPEG encoder).
"""
import json
import os
import subprocess
import time

import numpy as np
import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
SCENE = ROOT / "test" / "e2e" / "small_wall_ball.yaml"   # 128 elements hit by a ball, 160 x 90 images
FRAMES = 20
LIB = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
# render_node's subscriptions (the player waits for a subscriber on each; no /clock: it does
# not use sim time)
INPUTS = ["/edem/element_geometry", "/edem/element_states", "/edem/spring_breaks", "/edem/broken_springs",
          "/debris/states", "/dust/grid"]


def images(bag):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.render.compressed import image_of
    out = {}
    for m in BagReader(bag).messages(topics=["/render/image/compressed"]):
        im = deserialize_message(m.data, CompressedImage)
        t = im.header.stamp.sec * 10**9 + im.header.stamp.nanosec
        assert t not in out, f"two images of stamp {t}"
        assert im.format == "rgb8; jpeg compressed bgr8"
        out[t] = (bytes(im.data), image_of(im))
    return out


def test_a_replayed_bag_gives_the_live_images(tmp_path):
    from conftest import next_domain_id
    t0 = time.monotonic()
    live = tmp_path / "live"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    res = subprocess.run(netns_cmd([str(LIB / "dsim"), "run", str(SCENE), "--frames", str(FRAMES),
                                    "--out", str(live), "--slow-motion", "2.5"]), env=env, capture_output=True,
                         text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    s = json.loads((live / "summary.json").read_text())
    assert s["springs_broken"] > 0 and s["elements_fractured"] > 0 and s["debris_spawned"] > 0
    # run.mp4: 60 Hz frames slowed 2.5x play at 24 fps, and the file says so
    assert s["slow_motion"] == 2.5 and s["video_fps"] == 24.0
    probe = subprocess.run(["ffprobe", "-v", "error", "-show_entries", "stream=r_frame_rate:format_tags=slow_motion",
                            "-of", "json", str(live / "run.mp4")], capture_output=True, text=True, check=True)
    info = json.loads(probe.stdout)
    assert info["streams"][0]["r_frame_rate"] == "24/1" and info["format"]["tags"]["slow_motion"] == "2.5"

    rep = tmp_path / "replay"
    rep.mkdir()
    # the recorder is subscribed to /render/image/compressed before the player starts; render_node is
    # lockstepped by the player (nothing dropped however slow it draws)
    script = (
        f'"{LIB / "render_node"}" --ros-args --params-file {SCENE} -p report_file:={rep / "render.json"} '
        f'> {rep / "render.log"} 2>&1 & N=$!; '
        f'"{LIB / "bag_recorder"}" --ros-args -p output:={rep / "bag"} -p "topics:=[\'/render/image/compressed\']" '
        f'> {rep / "rec.log"} 2>&1 & R=$!; '
        f'for i in $(seq 200); do grep -q "recording /render/image/compressed" {rep / "rec.log"} && break; sleep 0.1; done; '
        f'"{ROOT / "dsim"}" play {live / "bag"} --rate 2.0 --lockstep render_node --topics {" ".join(INPUTS)} '
        f'> {rep / "play.log"} 2>&1; P=$?; '
        f'sleep 1; kill -INT $N $R; wait $N $R; exit $P')
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    res = subprocess.run(netns_cmd(["bash", "-c", script]), env=env, capture_output=True, text=True, timeout=180)
    logs = "".join(f"--- {f}\n" + (rep / f).read_text()[-1500:] for f in ("render.log", "rec.log", "play.log"))
    assert res.returncode == 0, res.stderr[-2000:] + logs

    a, b = images(live / "bag"), images(rep / "bag")
    assert len(a) == FRAMES + 1 == s["messages_recorded"]["/render/image/compressed"]
    assert "/render/image" not in s["messages_recorded"]          # the raw images are optional, off
    assert sorted(b) == sorted(a), f"replay drew frames {sorted(b)}, live {sorted(a)}\n{logs}"
    differ = [t for t in a if a[t][0] != b[t][0]]
    assert not differ, f"{len(differ)} of {len(a)} frames differ (first at stamp {differ[0]} ns, " \
                       f"max |diff| {np.abs(a[differ[0]][1].astype(int) - b[differ[0]][1]).max()})"
    r = json.loads((rep / "render.json").read_text())
    assert r["frames_drawn"] == FRAMES + 1
    assert time.monotonic() - t0 < 90
