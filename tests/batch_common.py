"""Shared by the batch tests: tiny targets of tilted_plane (well determined at 48x36) and their jobs."""
import numpy as np

import thinlens as tl
from thinlens.batch import Job
from thinlens.scenes import example_path
from thinlens.camera import builtin_twin

SCENE = str(example_path("tilted_plane"))
SIZE = {"width": "48", "height": "36", "spp": "16"}
DEFINES = tuple(SIZE.items())
FIT = {"spp": 16}


def render_target(path, focus_dist, defocus_angle, seed=5):
    s = tl.load_scene(SCENE, **SIZE, focus_dist=focus_dist, defocus_angle=defocus_angle)
    img = np.array(__import__("mitsuba").render(builtin_twin(s), spp=256, seed=seed), dtype=np.float32)
    return str(tl.write_exr(path, img, {"focus_dist": focus_dist, "defocus_angle": defocus_angle}))


def job(id, target, truth, scene=SCENE):
    """A job started near its truth (5% off): the tests check the batch, not the blind search."""
    return Job(id=id, scene=scene, target=target, init=(truth[0] * 1.05, truth[1] * 0.95), defines=DEFINES)
