"""What the scene needs: the depths the camera sees, the cheapest integrator that renders it exactly, the blur in pixels."""
from __future__ import annotations

import math

import mitsuba as mi
import numpy as np

from ..bridge import Renderer
from ..camera import camera_dict, film_size, get_lens, pinhole_depths, printed, sensor_of, with_sensor


def scene_depths(scene, n: int = 48) -> np.ndarray:
    """Camera-axis depths of the surfaces seen by pinhole rays through an n x n grid (misses dropped)."""
    u = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(u, u)
    z = pinhole_depths(scene, np.stack([x.ravel(), y.ravel()], axis=1))
    return z[np.isfinite(z)]


def choose_integrator(scene, *, spp: int = 4, size: int = 24):
    """The cheapest integrator that renders this scene's image exactly as its own; and why.

    Candidates are checked by rendering a small crop-free version with the
    same seed; the scene's integrator is kept unless a candidate's image is
    the same to float rounding. Today's candidate: ``direct`` with no BSDF
    samples when every emitter is a delta light (a BSDF sample can never hit
    one, so those samples only cost time).
    """
    integ = scene.integrator()
    name = integ.class_name()
    if name != "DirectIntegrator":
        return integ, f"{name} (the scene's own)"
    emitters = scene.emitters()
    delta = [e.is_delta_light() if hasattr(e, "is_delta_light") else
             bool(int(e.flags()) & int(mi.EmitterFlags.Delta)) for e in emitters]
    if not emitters or not all(delta):
        return integ, f"{name} (the scene's own)"
    emitter_samples = int(printed(integ, "emitter_samples") or 1)
    if printed(integ, "bsdf_samples") == "0":
        return integ, f"{name} (the scene's own, already without BSDF samples)"
    cheap = mi.load_dict({"type": "direct", "emitter_samples": emitter_samples, "bsdf_samples": 0})
    small = with_sensor(scene, camera_dict(scene, defocus_angle=max(get_lens(scene)[1], 1.0),
                                           film={"type": "hdrfilm", "width": size, "height": size},
                                           sampler={"type": "independent", "sample_count": spp}))
    lens = get_lens(small)
    ref = Renderer(small).render(*lens, 11, 0)
    alt = Renderer(small, integrator=cheap).render(*lens, 11, 0)
    if np.abs(ref - alt).max() <= 1e-5 * max(1.0, float(np.abs(ref).max())):
        return cheap, "direct with bsdf_samples=0 (all emitters are delta lights; same image checked by rendering)"
    return integ, f"{name} (the scene's own; the cheaper candidate rendered differently)"


def _max_blur_px(scene, lens, depths) -> float:
    f, a = lens
    s = sensor_of(scene)
    h, w = film_size(scene)
    pix = 2 * math.tan(math.radians(float(np.asarray(s.x_fov).ravel()[0])) / 2) / w
    t = math.tan(math.radians(a) / 2)
    return float(np.max(t * np.abs(1 - f / depths)) / pix) if len(depths) else 0.0
