"""The comparison/benchmark scripts in tiny configurations, and the baselines they rely on.

Each script runs in a subprocess (as a user would run it) on a few-pixel
image; the tests check the exit status, the files and their columns, and the
few figures that must hold at any size (dr_thinlens and the built-in agree at
one seed; their derivatives agree). About a minute in all on 2 cores.
"""
import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "THINLENS_SKIP_PROBE": "1"}


def run_script(name, *args, timeout=240):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args], cwd=ROOT, env=ENV,
                       capture_output=True, text=True, timeout=timeout)
    return p


def read_csv(path):
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        return r.fieldnames, list(r)


def test_compare_builtin_tiny(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import compare_builtin
    finally:
        sys.path.pop(0)
    p = run_script("compare_builtin.py", "tilted_plane", "--tiny", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr[-3000:]
    cols, rows = read_csv(tmp_path / "compare.csv")
    assert cols == compare_builtin.COLUMNS
    assert [r["scene"] for r in rows] == ["tilted_plane"]
    assert (tmp_path / "compare.md").read_text().startswith("# dr_thinlens against")
    assert (tmp_path / "tilted_plane_derivatives.png").stat().st_size > 1000
    r = {k: float(v) for k, v in rows[0].items() if k != "scene" and v != ""}
    # same seed, same lens map: the two cameras give the same image up to float rounding
    assert r["same_seed_max_abs_diff"] < 1e-4
    # independent seeds: as far apart as the built-in is from itself (tiny image: loose bounds)
    assert 0.7 < r["image_rmse_ratio_concentric"] < 1.4
    assert 0.7 < r["image_rmse_ratio_rejection"] < 1.4
    assert 0.7 < r["pinhole_rmse_ratio"] < 1.4
    # same seed: thinlens's interior Jacobian is the built-in's own AD
    assert r["jac_vs_builtin_ad_rel_f"] < 1e-3 and r["jac_vs_builtin_ad_rel_a"] < 1e-3
    assert r["forward_time_ratio"] > 0 and r["jacobian_time_ratio"] > 0
    assert r["new_lens_ms_literal"] > 0 and r["new_lens_ms_opaque"] > 0


def test_compare_builtin_bad_scene(tmp_path):
    p = run_script("compare_builtin.py", "no_such_scene", "--tiny", "--out", str(tmp_path))
    assert p.returncode != 0 and "no_such_scene" in p.stderr
    assert not (tmp_path / "compare.csv").exists()


def test_error_vs_time_tiny(tmp_path):
    p = run_script("bench/error_vs_time.py", "--tiny", "--shared-kernel-cache", "--out", str(tmp_path))
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    cols, rows = read_csv(tmp_path / "forward.csv")
    for c in ("method", "sampler", "spp", "seconds", "rmse"):
        assert c in cols
    assert {r["method"] for r in rows} == {"dr_thinlens/concentric", "dr_thinlens/rejection", "builtin"}
    assert all(float(r["rmse"]) > 0 and float(r["seconds"]) > 0 for r in rows)
    cols, rows = read_csv(tmp_path / "fit.csv")
    for c in ("method", "seconds", "renders", "focus_dist", "defocus_angle", "param_error"):
        assert c in cols
    methods = {r["method"] for r in rows}
    assert methods == {"levenberg-marquardt-blind", "levenberg-marquardt", "gauss-newton", "bfgs", "nelder-mead",
                       "adam", "adam-decorrelated", "grid"}
    for m in methods:  # one result row per method, after its history
        assert sum(r["final"] == "True" for r in rows if r["method"] == m) == 1
    for f in ("forward.png", "fit.png"):
        assert (tmp_path / f).stat().st_size > 1000
    summary = (tmp_path / "summary.md").read_text()
    assert "default (concentric, independent) / lesson" in summary and "render-equivalents" in summary


# --------------------------------------------------------------------------
# thinlens.baselines
# --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def B():
    os.environ.setdefault("THINLENS_SKIP_PROBE", "1")
    from thinlens import baselines
    return baselines


@pytest.mark.parametrize("sampler", ["independent", "stratified", "multijitter", "ldsampler", "orthogonal"])
def test_valid_spp_is_what_mitsuba_keeps(B, sampler):
    import mitsuba as mi
    for n in (1, 2, 4, 5, 16, 17, 30, 64, 100):
        v = B.valid_spp(sampler, n)
        assert v >= n
        s = mi.load_dict({"type": sampler, "sample_count": v})
        assert s.sample_count() == v, (sampler, n, v)


def test_uv_round_trip_and_chain_rule(B):
    f, a = 4.5, 2.5
    assert np.allclose(B.from_uv(B.to_uv(f, a)), (f, a))
    h = 1e-6
    uv = B.to_uv(f, a)
    num = [(B.from_uv(uv + h * e)[i] - B.from_uv(uv - h * e)[i]) / (2 * h) for i, e in enumerate(np.eye(2))]
    assert np.allclose(num, B.dparams_duv(f, a), rtol=1e-5)


@pytest.fixture(scope="module")
def tiny_scenes(B):
    from thinlens.scenes import example_path
    kw = dict(focus_dist=4.0, defocus_angle=3.0, spp=4, width=24, height=16)
    return (B.make_scene(example_path("spheres"), camera="dr_thinlens", **kw),
            B.make_scene(example_path("spheres"), camera="thinlens", **kw))


def test_builtin_jacobian_matches_interior_term(B, tiny_scenes):
    import inspect
    import thinlens as tl
    d, b = tiny_scenes
    kw = dict(edges=False) if "edges" in inspect.signature(tl.jacobian).parameters else {}
    img_d, j_d = tl.jacobian(d, focus_dist=4.0, defocus_angle=3.0, spp=4, seed=3, **kw)
    img_b, j_b = B.builtin_jacobian(b, focus_dist=4.0, defocus_angle=3.0, spp=4, seed=3)
    assert np.abs(img_d - img_b).max() < 1e-4
    for i in range(2):
        assert np.linalg.norm(j_d[..., i] - j_b[..., i]) < 1e-3 * np.linalg.norm(j_b[..., i])


def test_edge_mask_marks_silhouettes_only(B, tiny_scenes):
    from thinlens.scenes import example_path
    d, _ = tiny_scenes
    m = B.occlusion_edge_mask(d, lens_samples=16, dilate=0)
    assert 0.02 < m.mean() < 0.9  # spheres against ground and wall
    flat = B.make_scene(example_path("tilted_plane"), focus_dist=4.0, defocus_angle=3.0, spp=4, width=24, height=16)
    assert not B.occlusion_edge_mask(flat, lens_samples=16).any()


def test_adam_and_grid_move_towards_the_truth(B):
    import thinlens as tl
    from thinlens.scenes import example_path
    path = example_path("tilted_plane")
    size = dict(width=32, height=24)
    bi = B.make_scene(path, camera="thinlens", focus_dist=4.5, defocus_angle=2.5, spp=64, **size)
    target = B.render_builtin(bi, spp=64, seed=1)
    scene = tl.load_scene(path, spp=8, **size)
    g = B.grid_search(scene, target, focus_range=(3.0, 6.0), angle_range=(1.5, 4.0), n=4, spp=8)
    assert len(g.history) == 16 and g.renders == 16
    losses = [h["loss"] for h in g.history]
    assert all(x >= y for x, y in zip(losses, losses[1:]))  # the incumbent only improves
    assert min(h["eval_loss"] for h in g.history) == g.history[-1]["loss"]
    r = B.adam_fit(scene, target, init=(6.0, 1.5), spp=8, max_iters=6, lr=0.1, lr_final=0.05)
    assert len(r.history) == 6 and r.renders == 6
    assert math.isnan(r.focus_dist_stderr)
    assert [h["wall_time"] for h in r.history] == sorted(h["wall_time"] for h in r.history)
    e0 = abs(r.history[0]["params"][1] - 2.5)
    assert abs(r.defocus_angle - 2.5) < e0  # six steps at lr 0.1 in log tan(a/2) move the angle towards 2.5


def test_make_scene_rejects_rounded_spp(B):
    from thinlens.scenes import example_path
    with pytest.raises(ValueError, match="next valid"):
        B.make_scene(example_path("tilted_plane"), sampler="orthogonal", spp=16, width=8, height=8)
