"""The emission of area lights that camera rays hit first, apart from the rest of the image.

The image is linear in the radiance, so its lens Jacobian splits at the camera
ray's first vertex: I = I_seen + I_rest, with I_seen the emission of the area
light a camera ray hits first (:func:`first_hit_emission`) and I_rest all else.
Where a light far brighter than its surroundings is in view, nearly all of the
flow estimator's noise is its rim twins and pairs straddling the light's outline,
a draw of few samples in many under the light's radiance. I_seen's derivative
is primary visibility only (the light's outline, what occludes it, its texture),
which the AD method's edge term samples along the outline, with no such draw;
flow takes I_rest (:func:`thinlens.flow.flow_jacobian` with ``subtract_emission``),
whose samples keep the light's indirect effect only. Each part is unbiased, so
their sum is, and the image is still the flow's, ``render()``'s for the seed.
docs/jacobian.md §5 has the measurements.

:func:`split_choice` decides per scene: the split where camera rays hit an area
light, every area light's radiance is uniform and the integrator shows emitters
(``hide_emitters`` off, no media), and where the edge term can stand for I_seen: an
AD variant, a box pixel filter and every shape one the edge term traces (docs/edges.md).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import ad, backend
from .edges.curves import untraced_shapes
from .integrators import PATH_LIKE, VOLUMETRIC, _setting, has_media, integrator_name

#: Integrators whose image holds the emission a camera ray hits first (unless ``hide_emitters``).
SHOWS_EMITTERS = ("DirectIntegrator", "PathIntegrator") + PATH_LIKE + VOLUMETRIC
#: Camera rays a pixel with which :func:`shows_seen_light` looks for an area light in view.
PROBE_RAYS = 16


def first_hit_emission(scene, ray, active=True):
    """The radiance an area light emits toward the camera at the ray's first hit (0 where the hit is no light)."""
    si = scene.ray_intersect(mi.Ray3f(ray), active)
    emitter = si.shape.emitter()
    hit = si.is_valid() & (emitter != None) & active  # noqa: E711: Dr.Jit's pointer mask
    return dr.select(hit, emitter.eval(si, hit), 0.0)


class SeenEmission(mi.SamplingIntegrator):
    """I_seen: per camera ray, :func:`first_hit_emission` (the integrator the AD method traces for it)."""

    def __init__(self):
        super().__init__(mi.Properties())

    def sample(self, scene, sampler, ray, medium=None, active=True):
        return first_hit_emission(scene, ray, active), mi.Bool(active), []

    def aov_names(self):
        return []


def split_blocker(scene) -> str | None:
    """Why the AD method cannot stand for I_seen's derivative here (None: it can)."""
    if not backend.is_ad_variant():
        return f"the AD method needs an AD variant, not {mi.variant()!r}"
    untraced = untraced_shapes(scene)
    if untraced:
        return f"the edge term does not trace {', '.join(untraced)}, whose outlines I_seen's derivative needs"
    return None


def shows_seen_light(scene, sensor, integrator) -> bool:
    """Whether the integrator's image holds I_seen: one of PROBE_RAYS camera rays a pixel (film and lens
    points from a fixed stream) hits an area light, and every area light's radiance is uniform (the AD
    interior term would not follow a textured light's own jumps, a checkerboard's)."""
    if (integrator_name(integrator) not in SHOWS_EMITTERS or _setting(integrator, "hide_emitters", False)
            or has_media(scene)):
        return False
    lights = [sh.emitter() for sh in scene.shapes() if sh.emitter() is not None]
    if not lights or any(mi.has_flag(e.flags(), mi.EmitterFlags.SpatiallyVarying) for e in lights):
        return False
    W, H = (int(v) for v in sensor.film().crop_size())
    n = W * H * PROBE_RAYS
    rng = mi.PCG32(n, mi.UInt64(0x5EE1), dr.arange(mi.UInt64, n))  # fixed: the choice is not the samples'
    idx = dr.arange(mi.UInt32, n) // PROBE_RAYS
    film = (mi.Vector2f(mi.Float(idx % W), mi.Float(idx // W)) + mi.Vector2f(rng.next_float32(), rng.next_float32()))
    with dr.suspend_grad():
        ray, _ = sensor.sample_ray(mi.Float(sensor.shutter_open()), mi.Float(0.5), film / mi.ScalarVector2f(W, H),
                                   mi.Point2f(rng.next_float32(), rng.next_float32()))
        return bool(dr.any(dr.max(first_hit_emission(scene, ray)) > 0))


def split_choice(scene, sensor, integrator, split: bool | None) -> bool:
    """Whether :func:`thinlens.render.jacobian`'s flow method splits I_seen off: ``split`` None (auto) where
    :func:`shows_seen_light`, the pixel filter is a box and no :func:`split_blocker` stands; True: split
    (ValueError where a blocker stands; a textured light's derivative is then its texture's AD interior
    term and its outline's edge term, another pixel filter's edge term is not validated: it warns)."""
    if split is None:  # the edge term is validated against finite differences with a box pixel filter only
        return (sensor.pixel_filter.is_identity and shows_seen_light(scene, sensor, integrator)
                and split_blocker(scene) is None)
    if split:
        reason = split_blocker(scene)
        if reason is not None:
            raise ValueError(f"jacobian(split_emission=True): {reason}")
    return bool(split)


def seen_jacobian(scene, sensor, spp: int, seed: int) -> np.ndarray:
    """∂I_seen/∂(focus_dist, defocus_angle per degree), (H, W, 3, 2): the AD method on :class:`SeenEmission`
    (interior term at ``spp``, the edge term at :func:`thinlens.edges.budgeted_boundary_jacobian`'s budget:
    a uniform light has no interior term, so the budget's most, 4 x spp, whose rays see one surface each),
    from a seed of its own."""
    own = int(mi.sample_tea_32(int(seed) & 0xFFFFFFFF, 0x5EE1)[0])
    return ad.ad_jacobian(scene, sensor, SeenEmission(), spp, own, True, None)[1]
