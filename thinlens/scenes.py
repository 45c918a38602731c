"""Bundled example scenes and their textures.

The examples live in ``examples/`` as Mitsuba XML; each exposes ``$width``,
``$height`` and ``$spp`` (with defaults) so tests and benchmarks can load them
small. Textures are smooth (band-limited noise, bilinear lookup): a texture
edge would be a discontinuity of the integrand, whose derivative no interior
AD term carries.

- ``tilted_plane``: one textured plane at 60 degrees to the view, lit by a
  directional light. Depth varies across the image, so focus_dist and
  defocus_angle are both identifiable from the interior blur alone.
- ``spheres``: spheres at several depths in front of a textured ground and
  back wall, under a constant sky. Silhouettes blur over what lies behind
  them: the occlusion-edge case.
- ``single_plane``: one fronto-parallel textured plane (only
  tan(angle/2)*|1 - focus_dist/z| is identifiable).
- ``box_wall``: a textured cube (triangle mesh) at depth 5 in front of a
  textured wall at depth 10: mesh silhouettes and creases.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "examples"
EXAMPLES = ("tilted_plane", "spheres", "single_plane", "box_wall")


def example_path(name: str) -> Path:
    if name not in EXAMPLES:
        raise ValueError(f"example: unknown name {name!r}; expected one of {', '.join(EXAMPLES)}")
    return EXAMPLES_DIR / f"{name}.xml"


def smooth_noise_texture(size: int = 256, seed: int = 0, scales=(4, 8, 16, 32)) -> np.ndarray:
    """A tileable, band-limited RGB noise image in [0.05, 0.95], float32 (H, W, 3).

    Sum of octaves of white noise low-passed in Fourier space: smooth at the
    texel scale (bilinear lookups are then continuous), contrast at
    feature sizes from 1/4 to 1/32 of the texture (``scales`` cycles per texture).
    """
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    out = np.zeros((size, size, 3))
    for s in scales:
        # an annulus around s cycles per texture
        band = np.exp(-0.5 * ((f * size - s) / (0.4 * s)) ** 2)
        for c in range(3):
            w = rng.standard_normal((size, size))
            layer = np.real(np.fft.ifft2(np.fft.fft2(w) * band))
            out[..., c] += layer / (layer.std() * s ** 0.5)
    out -= out.mean(axis=(0, 1))
    out /= 3.0 * out.std()
    return np.clip(0.5 + 0.45 * out, 0.05, 0.95).astype(np.float32)


def write_textures(directory: Path = EXAMPLES_DIR) -> list[Path]:
    """(Re)generate the examples' textures as 8-bit PNG (deterministic)."""
    import matplotlib.image as mpimg
    paths = []
    for name, seed in (("noise_a.png", 1), ("noise_b.png", 2), ("noise_c.png", 3)):
        p = Path(directory) / "textures" / name
        p.parent.mkdir(parents=True, exist_ok=True)
        mpimg.imsave(p, smooth_noise_texture(256, seed))
        paths.append(p)
    return paths


def with_sensor(scene, sensor) -> "mi.Scene":
    """A new scene with ``scene``'s integrator, shapes and emitters and ``sensor`` first.

    ``sensor`` is a sensor dict or object; the scene's other sensors follow it.
    Shapes and emitters are shared, not copied.
    """
    import mitsuba as mi
    d = {"type": "scene", "integrator": scene.integrator(), "sensor_0": sensor}
    for i, s in enumerate(scene.sensors()[1:], 1):
        d[f"sensor_{i}"] = s
    for i, sh in enumerate(scene.shapes()):
        d[f"shape_{i}"] = sh
    for i, e in enumerate(scene.emitters()):
        if e.get_shape() is None:  # area emitters come with their shape
            d[f"emitter_{i}"] = e
    return mi.load_dict(d)


def camera_dict(scene, kind: str = "dr_thinlens", *, focus_dist=None, defocus_angle=None, film=None,
                sampler=None) -> dict:
    """A sensor dict with the pose, fov, clip planes, film, sampler and lens of the scene's dr_thinlens.

    ``kind``: ``dr_thinlens`` (its aperture map and pixel filter too), ``thinlens`` (Mitsuba's
    built-in, aperture_radius = focus_dist * tan(defocus_angle / 2)) or
    ``perspective`` (the pinhole). ``focus_dist``/``defocus_angle`` replace the
    scene's lens, ``film``/``sampler`` (dicts or objects) its film and sampler;
    otherwise the scene's film object is shared and its sampler cloned (same type and
    sample count: a seed gives the same samples).
    """
    import mitsuba as mi
    import numpy as np
    from .render import builtin_thinlens_params, get_lens, sensor_of
    from .sensor import _matrix
    s = sensor_of(scene)
    f0, a0 = get_lens(scene)
    f = f0 if focus_dist is None else focus_dist
    a = a0 if defocus_angle is None else defocus_angle
    d = {"type": kind, "fov": float(np.asarray(s.x_fov).ravel()[0]), "fov_axis": "x",
         "near_clip": s.near_clip, "far_clip": s.far_clip,
         "to_world": mi.ScalarTransform4f(_matrix(s.to_world).astype(np.float32)),
         # the sampler is cloned: mi.render(twin, spp=N) sets its sampler's sample count, which on a
         # shared sampler silently changed the scene's own spp (and fit()'s default) for later calls
         "film": s.film() if film is None else film, "sampler": s.sampler().clone() if sampler is None else sampler}
    if kind == "dr_thinlens":
        d.update(focus_dist=float(f), defocus_angle=float(a), aperture=s.aperture, pixel_filter=s.pixel_filter.spec)
    elif kind == "thinlens":
        d.update(builtin_thinlens_params(f, a))
    elif kind != "perspective":
        raise ValueError(f"kind: expected 'dr_thinlens', 'thinlens' or 'perspective', got {kind!r}")
    return d


def builtin_twin(scene, kind: str = "thinlens"):
    """The scene with Mitsuba's own camera (``thinlens`` or ``perspective``) in place of its dr_thinlens.

    Same pose, fov, clip planes and lens; the film object is shared and the
    sampler cloned, so for one seed both render the same image (concentric
    aperture), and rendering the twin at some spp leaves the scene's own alone.
    Change its lens with :func:`set_builtin_lens`.
    """
    if kind not in ("thinlens", "perspective"):
        raise ValueError(f"kind: expected 'thinlens' or 'perspective', got {kind!r}")
    return with_sensor(scene, camera_dict(scene, kind))


def set_builtin_lens(scene, focus_dist, defocus_angle):
    """Set the built-in ``thinlens`` first sensor of ``scene`` to the lens (focus_dist, defocus_angle)."""
    import mitsuba as mi
    from .render import builtin_thinlens_params
    p = mi.traverse(scene.sensors()[0])
    for k, v in builtin_thinlens_params(focus_dist, defocus_angle).items():
        p[k] = v
    p.update()
