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


