"""scripts/render.py: outputs and bad input (exit 2, one line, no traceback, no file)."""
import subprocess
import sys
from pathlib import Path

import pytest

import thinlens as tl
from thinlens.imageio import read_metadata
from thinlens.scenes import example_path

ROOT = Path(__file__).resolve().parent.parent
SCENE = str(example_path("spheres"))


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "render.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_render_cli_writes_exr_with_metadata(tmp_path):
    out = tmp_path / "a.exr"
    r = run(SCENE, "--focus-dist", 6.5, "--defocus-angle", 2, "--spp", 4, "--seed", 3, "-o", out)
    assert r.returncode == 0, r.stderr
    img = tl.read_image(out)
    assert img.shape == (192, 256, 3)
    m = read_metadata(out)
    assert m["focus_dist"] == 6.5 and m["spp"] == 4 and m["seed"] == 3


@pytest.mark.parametrize("args, word", [
    (["--focus-dist", 0, "--defocus-angle", 2], "focus_dist"),
    (["--focus-dist", "nan", "--defocus-angle", 2], "focus_dist"),
    (["--focus-dist", 3, "--defocus-angle", 180], "defocus_angle"),
    (["--focus-dist", 3, "--defocus-angle", -1], "defocus_angle"),
    (["--focus-dist", 3, "--defocus-angle", 1, "--aperture", "hex"], "aperture"),
    (["--focus-dist", 3, "--defocus-angle", 1, "--spp", 0], "spp"),
])
def test_render_cli_bad_input(tmp_path, args, word):
    out = tmp_path / "o.exr"
    r = run(SCENE, *args, "-o", out)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and word in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_render_cli_unreadable_scene(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene")
    for scene in (tmp_path / "missing.xml", bad):
        r = run(scene, "--focus-dist", 3, "--defocus-angle", 1, "-o", tmp_path / "o.png")
        assert r.returncode == 2 and "Traceback" not in r.stderr and scene.name in r.stderr
        assert not (tmp_path / "o.png").exists()
