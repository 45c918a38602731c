"""The integrator the AD Jacobian traces in place of a scene's own.

``jacobian(method="ad")`` needs an integrator whose forward-mode AD carries
the camera ray's derivatives. Mitsuba's own split three ways:

| scene's integrator | the AD Jacobian traces | why |
|---|---|---|
| ``direct``, ``path`` | itself | AD through the camera ray as it is |
| ``prb``, ``prb_projective`` | ``path``, same ``max_depth``, ``rr_depth``, ``hide_emitters`` | they detach the camera ray (no camera derivatives); their primal image is ``path``'s, sample for sample (same seeds) |
| ``volpath``, ``volpathmis``, ``prbvolpath``, no medium in the scene | ``path``, same settings | Dr.Jit 1.5 aborts the process compiling their symbolic loop's forward derivative (LLVM: "Instruction does not dominate all uses"); without media they estimate ``path``'s image (other samples, the same expectation) |
| the same, with a medium | none: ``flow`` | the same abort; with evaluated loops it compiles, but 4 x 256 spp at 32 x 24 px had not ended in 10 minutes |
| ``prb_basic``, ``direct_projective``, others | none: ``flow`` | no stand-in with the same image (``prb_basic`` never samples emitters, so it misses delta lights) |

Where there is none, ``jacobian(method="ad")`` raises ValueError and the fit
takes ``flow`` (:func:`thinlens.fitting.choice.candidates`).

Each sample's radiance passes :func:`finite_tangent`: a sample whose derivative
is not finite counts as 0. Mitsuba's emitter sampling from a camera ray's hit on
an area light toward that light, where the light's plane is not exact in float,
overflows the forward derivative of a contribution of ~0; the true derivative
there is the constant emission's, 0 (docs/edges.md §7c has the measurements).

The fit's Jacobians only weight its estimating equation, whose residuals
are the scene's own integrator's renders: a stand-in with the same expected
image changes no estimate's expectation.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .camera import printed, sensor_of

#: Python class names of Mitsuba's AD integrators whose primal image is ``path``'s with the same settings.
PATH_LIKE = ("PRBIntegrator", "PathProjectiveIntegrator")
#: Mitsuba integrators (``class_name()``, or the Python class's name) whose volumetric loop Dr.Jit 1.5
#: cannot differentiate symbolically.
VOLUMETRIC = ("VolumetricPathIntegrator", "VolpathMisIntegratorImpl", "PRBVolpathIntegrator")


def integrator_name(integ) -> str:
    """The integrator's class as Mitsuba names it (C++ plugins' ``class_name()``, Python ones' class)."""
    return type(integ).__name__ if isinstance(integ, mi.ad.integrators.common.ADIntegrator) else integ.class_name()


def _setting(integ, name, default):
    """An integrator's setting: the Python attribute (AD integrators), else its printed value."""
    if hasattr(integ, name) and not callable(getattr(integ, name)):
        return getattr(integ, name)
    value = printed(integ, name)
    if value is None:
        return default
    return value == "true" if isinstance(default, bool) else type(default)(value)


def has_media(scene) -> bool:
    """Whether a medium is anywhere in the scene: the sensor's, or a shape's interior or exterior."""
    if sensor_of(scene).get_medium() is not None:
        return True
    return any(sh.interior_medium() is not None or sh.exterior_medium() is not None for sh in scene.shapes())


def _path_like(integ) -> object:
    return mi.load_dict({"type": "path", "max_depth": int(_setting(integ, "max_depth", -1)),
                         "rr_depth": int(_setting(integ, "rr_depth", 5)),
                         "hide_emitters": bool(_setting(integ, "hide_emitters", False))})


def ad_trace(scene, integ):
    """The integrator the AD Jacobian traces for the scene's integrator ``integ`` (the module's table), or None."""
    name = integrator_name(integ)
    if name in VOLUMETRIC:
        return None if has_media(scene) else _path_like(integ)
    if name in PATH_LIKE:
        return _path_like(integ)
    if isinstance(integ, mi.ad.integrators.common.ADIntegrator):
        return None
    return integ


class _FiniteTangent(dr.CustomOp):
    """The identity on a sample's radiance, with its derivative 0 on a lane where it is not finite."""

    def eval(self, x):
        return type(x)(x)

    @staticmethod
    def _finite(g):
        return dr.select(dr.all(dr.isfinite(g)), g, 0.0)

    def forward(self):
        self.set_grad_out(self._finite(self.grad_in("x")))

    def backward(self):
        self.set_grad_in("x", self._finite(self.grad_out()))

    def name(self):
        return "finite_tangent"


def finite_tangent(spec):
    """``spec`` (a sample's radiance), its AD derivative set to 0 on lanes where it is not finite."""
    return dr.custom(_FiniteTangent, spec)


class FiniteTangents(mi.SamplingIntegrator):
    """``inner`` with :func:`finite_tangent` on every sample's radiance, for Mitsuba's own ``render`` (which
    splats into the film: the films whose rfilter is not a box)."""

    def __init__(self, inner):
        super().__init__(mi.Properties())
        self.inner = inner

    def sample(self, scene, sampler, ray, medium=None, active=True):
        spec, valid, aovs = self.inner.sample(scene, sampler, ray, medium, active)
        return finite_tangent(spec), valid, aovs

    def aov_names(self):
        return self.inner.aov_names()
