"""The Cycles target of tests/data/cycles against its Mitsuba description, at the truth (see compare.py).

target.exr: Blender Cycles 4.2 (make_target.py), Blackman-Harris 1.5 px, 4096 samples. At
1024 spp x 2 seeds (compare.py) the measured RMSE ratio to the expected noise was 1.03 with the
target's filter, 3.0 with a box and 5.5 with the Blackman-Harris window at half the width (no
Cycles doubling). Here at 256 spp x 2 (quicker): bounds from the same measurement, the noise
being Mitsuba's (Cycles' own, 0.0014, measured from a second seed, is not shipped).
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import thinlens as tl

DATA = Path(__file__).resolve().parent / "data" / "cycles"
sys.path.insert(0, str(DATA))
import compare  # noqa: E402

CYCLES_NOISE = 0.0014  # rmse(seed 0 - seed 1) / sqrt 2 of two 4096-sample Cycles renders


@pytest.fixture(scope="module")
def target():
    meta = json.loads((DATA / "target.json").read_text())
    return tl.read_image(DATA / "target.exr").astype(np.float64)[..., :3], meta


def test_target_is_small_and_described(target):
    img, meta = target
    assert (DATA / "target.exr").stat().st_size < 1_000_000
    assert img.shape == (72, 96, 3) and np.all(np.isfinite(img))
    assert meta["pixel_filter"]["thinlens_spec"] == "blackman-harris:1.5"
    f, a = tl.lensterms.lens_from_blender(meta["blender"]["dof.focus_distance"], meta["blender"]["aperture_fstop"],
                                          lens_mm=meta["blender"]["lens"])
    assert (f, a) == pytest.approx((meta["thinlens"]["focus_dist"], meta["thinlens"]["defocus_angle"]))


def test_mitsuba_matches_cycles_at_the_truth(target):
    img, meta = target
    truth = meta["thinlens"]
    r = compare.compare(img, "blackman-harris:1.5", truth, 256, CYCLES_NOISE)
    box = compare.compare(img, "box", truth, 256, CYCLES_NOISE)
    print(f"\nBH: rmse {r['rmse']:.5f} noise {r['noise']:.5f}; box: rmse {box['rmse']:.5f}; gains {r['gains']}")
    assert r["rmse"] < 1.2 * r["noise"]          # measured 1.03 at 1024 spp
    assert box["rmse"] > 1.5 * box["noise"]      # the filter matters at this noise
    assert np.allclose(r["gains"], 1.0, atol=0.01)  # same emission units: no exposure difference
