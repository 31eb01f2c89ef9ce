"""Golden images: the three paper scenes through the whole pipeline in one process
(EDEM, debris, dust, renderer; destruction_sim.pipeline), drawn at a fixed frame and
compared with the PNGs in test/render/golden/ within a tolerance.

Regenerate them on purpose (after a change that is meant to alter the pictures) with

    DSIM_REGEN_GOLDEN=1 ./dsim test test/render/test_golden.py

and look at them before committing."""
import os

import numpy as np
import pytest

from harness import ROOT

pytestmark = [pytest.mark.slow]
GOLDEN = ROOT / "test" / "render" / "golden"
FRAME = 12                      # 0.2 s: the impact is under way in all three scenes
W, H = 320, 180
# llvmpipe is deterministic on one machine; the tolerance absorbs rounding differences of
# another CPU: at most 1 % of the pixels off by more than 24 levels, mean difference < 1.5
TOL_FRACTION, TOL_LEVEL, TOL_MEAN = 0.01, 24, 1.5


def _draw(name):
    """(image at FRAME, image 4 frames later, the pipeline)."""
    from destruction_sim.core import scene
    from destruction_sim.pipeline import InProcess
    cfg = scene.load_scene_file(ROOT / "config" / f"{name}.yaml")
    cfg.sleep = False       # the goldens pin the renderer on the full integration's frames
    p = InProcess(cfg, W, H)
    try:
        for _ in range(FRAME + 1):
            p.step()
        img = p.render()
        for _ in range(4):
            p.step()
        return img, p.render(), p
    finally:
        p.release()


@pytest.mark.parametrize("name", ["wall_ball", "fragile_wall_ball", "column_ball"])
def test_scene_matches_its_golden_image(name, tmp_path):
    from destruction_sim.render.video import read_png, write_png
    img, later, p = _draw(name)
    assert p.sim.springs_broken > 0 and p.sim.elements_fractured > 0      # something to see
    assert p.debris.state.n > 0 and p.dust.density.sum() > 0
    path = GOLDEN / f"{name}_f{FRAME}.png"
    if os.environ.get("DSIM_REGEN_GOLDEN") == "1":
        write_png(path, img)
        print(f"regenerated {path}")
    golden = read_png(path)
    assert golden.shape == img.shape
    d = np.abs(golden.astype(np.int16) - img.astype(np.int16)).max(axis=2)
    write_png(tmp_path / f"{name}_now.png", img)
    frac = float((d > TOL_LEVEL).mean())
    assert frac <= TOL_FRACTION and d.mean() < TOL_MEAN, \
        f"{name}: {100 * frac:.2f} % of pixels differ by > {TOL_LEVEL}, mean {d.mean():.2f} (image: {tmp_path})"
    # the comparison can fail: the same scene four frames later is far off
    d_later = np.abs(golden.astype(np.int16) - later.astype(np.int16)).max(axis=2)
    assert float((d_later > TOL_LEVEL).mean()) > TOL_FRACTION
