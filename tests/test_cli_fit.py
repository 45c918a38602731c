"""scripts/fit_focus.py: a fit end to end, its JSON, and bad input (exit 2, one line, nothing written)."""
import json
import subprocess
import sys
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

import thinlens as tl
from thinlens.scenes import example_path
from thinlens.camera import builtin_twin

ROOT = Path(__file__).resolve().parent.parent
SCENE = str(example_path("tilted_plane"))
SMALL = ["-D", "width=32", "-D", "height=24", "-D", "spp=8"]


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "fit_focus.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    d = tmp_path_factory.mktemp("t")
    s = tl.load_scene(SCENE, width=32, height=24, spp=8, focus_dist=4.0, defocus_angle=3.0)
    img = np.array(mi.render(builtin_twin(s), spp=512, seed=5), dtype=np.float32)
    p = tl.write_exr(d / "target.exr", img, dict(focus_dist=4.0, defocus_angle=3.0))
    return p, img


def test_fit_cli_writes_json_and_plot(target, tmp_path):
    path, _ = target
    out, plot = tmp_path / "r.json", tmp_path / "r.png"
    r = run(SCENE, path, *SMALL, "--init", "4.3,2.7", "--spp", 8, "--json", out, "--plot", plot, "--quiet",
            "--report", "blender", "--lens-mm", 50, "--sensor-width-mm", 36)
    assert r.returncode in (0, 1, 3), r.stderr  # 1 failed, 3 undetermined: reported, not errors
    assert "focus_dist" in r.stdout and "±" in r.stdout and "renders" in r.stdout
    d = json.loads(out.read_text())
    assert d["status"] in ("converged", "undetermined", "failed")
    assert r.returncode == {"converged": 0, "failed": 1, "undetermined": 3}[d["status"]]
    assert {"focus_dist", "defocus_angle", "focus_dist_stderr", "defocus_angle_stderr", "covariance",
            "precision", "spp", "stages", "history", "report"} <= set(d)
    # the report is lensterms.report of the estimate and its covariance
    from thinlens import lensterms
    rep = d["report"]
    want = lensterms.report(d["focus_dist"], d["defocus_angle"], np.array(d["covariance"]),
                            terms="blender", lens_mm=50, sensor_width_mm=36)
    assert rep["values"] == pytest.approx(want["values"]) and rep["stderr"] == pytest.approx(want["stderr"])
    assert f"blender: {want['text']}" in r.stdout and rep["text"].startswith("f/")
    assert plot.stat().st_size > 10_000


def _script():
    import importlib.util
    spec = importlib.util.spec_from_file_location("fit_focus_script", ROOT / "scripts" / "fit_focus.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bad(tmp_path, target_path, *extra):
    """Bad input, run in-process through the same entry point as the script (thinlens.cli.run)."""
    import contextlib
    import io
    from thinlens.cli import run as cli_run
    out = tmp_path / "r.json"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli_run(_script().main, [SCENE, str(target_path), *SMALL, "--json", str(out), "--quiet",
                                      *map(str, extra)])
    text = err.getvalue()
    assert rc == 2, (rc, text)
    assert "Traceback" not in text and len(text.strip().splitlines()) == 1, text
    assert not out.exists()
    return text


def test_size_mismatch(target, tmp_path):
    p = tl.write_exr(tmp_path / "big.exr", np.ones((30, 40, 3), np.float32) * np.arange(40)[None, :, None])
    err = bad(tmp_path, p)
    assert "40x30" in err and "32x24" in err


def test_constant_target(tmp_path):
    p = tl.write_exr(tmp_path / "c.exr", np.full((24, 32, 3), 0.5, np.float32))
    assert "constant" in bad(tmp_path, p)


@pytest.mark.parametrize("init, word", [("0,1", "focus_dist"), ("3,180", "defocus_angle"), ("3", "--init"),
                                        ("nan,1", "focus_dist")])
def test_bad_init(target, tmp_path, init, word):
    assert word in bad(tmp_path, target[0], "--init", init)


def test_unknown_solver(target, tmp_path):
    assert "solver" in bad(tmp_path, target[0], "--solver", "adam")


def test_unknown_exposure(target, tmp_path):
    assert "--exposure" in bad(tmp_path, target[0], "--exposure", "auto")


@pytest.mark.parametrize("extra, word", [(["--report", "arnold"], "--report"),
                                         (["--report", "blender"], "--lens-mm"),
                                         (["--report", "physical", "--lens-mm", "-5"], "lens_mm"),
                                         (["--lens-mm", "50"], "--report")])
def test_bad_report(target, tmp_path, extra, word):
    assert word in bad(tmp_path, target[0], *extra)


def test_unreadable_files(target, tmp_path):
    assert "missing.exr" in bad(tmp_path, tmp_path / "missing.exr")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"nope")
    assert "junk.exr" in bad(tmp_path, junk)
    r = run(tmp_path / "none.xml", target[0], "--quiet")
    assert r.returncode == 2 and "none.xml" in r.stderr and "Traceback" not in r.stderr


def test_a_renderer_error_is_one_line_and_exit_1(target, tmp_path, monkeypatch):
    """A non-finite Jacobian inside the solver's callback reaches the user as one line naming the lens."""
    import contextlib
    import io
    from thinlens.cli import run as cli_run
    from thinlens import bridge
    from thinlens.render import RenderError
    real = bridge.jacobian  # what the solver's callback renders through

    def broken(scene, **kw):
        img, jac = real(scene, **kw)
        if kw.get("spp") and kw["spp"] >= 8:  # the solver's evaluations (the scale's Jacobian is at spp 2)
            jac[0, 0, 0, 0] = np.nan
            if not np.all(np.isfinite(jac)):
                raise RenderError(f"jacobian at lens (focus_dist={kw['focus_dist']:.6g}, "
                                             f"defocus_angle={kw['defocus_angle']:.6g}) produced 1 non-finite "
                                             "derivatives")
        return img, jac
    monkeypatch.setattr(bridge, "jacobian", broken)
    out = tmp_path / "r.json"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli_run(_script().main, [SCENE, str(target[0]), *SMALL, "--init", "4.3,2.7", "--spp", "8",
                                      "--json", str(out), "--quiet"])
    text = err.getvalue().strip()
    assert rc == 1, (rc, text)
    assert len(text.splitlines()) == 1 and "Traceback" not in text and "CpuCallback" not in text, text
    assert "jacobian at lens (focus_dist=" in text and "non-finite" in text, text
    assert json.loads(out.read_text())["status"] == "failed"
