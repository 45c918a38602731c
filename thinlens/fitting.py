"""Recovering focus_dist and defocus_angle from a target image.

The data's way through :func:`fit`:

1. **Checks.** The target must match the film (H, W); NaN/Inf pixels are
   masked with a warning; a constant target is refused.
2. **What the scene needs.** :func:`choose_integrator` renders with the
   scene's own integrator unless a cheaper one gives the same image for this
   scene (checked by rendering). Only the two lens parameters carry
   derivatives.
3. **Parameterisation.** The solvers work on ``s = z_ref / focus_dist``
   (scaled inverse focus: blur is affine in it at a fixed depth) and
   ``v = log tan(defocus_angle / 2)``; every (s > 0, v) is a valid lens, so
   the bounds focus_dist > 0 and 0 < defocus_angle < 180 hold by
   construction. Results are reported in world units and degrees.
4. **Global stage** (no ``init``; :mod:`thinlens.search`): a grid of lenses
   scored on full-resolution windows of the target where it has structure,
   by the noise-corrected loss of two independent renders (whose
   expectation has no variance term: the render's noise cannot prefer the
   smallest blur); lenses within noise of the best beyond its neighbours are
   raced at more samples; a local zoom around each start.
5. **Unbiased refinement** at full resolution: Newton's method
   (``optimistix.Newton``) on the estimating equation of two independent
   renders (below), first at spp/4 for every start (one whose Newton model
   cannot reach the best loss so far is dropped at its first evaluation; of
   the rest the better by the noise-corrected loss is kept, with a warning
   when the runner-up is within noise), ending at its first step shorter
   than ``FitConfig.refine_step`` Monte Carlo standard errors
   (:func:`_noise_covariance`).
6. **Final stage** at the fit's spp with fresh seeds, ending at its first
   Newton step shorter than ``FitConfig.one_step`` standard errors (the
   point that step reaches is the result: the one-step estimator); then at
   more spp while the stderrs miss ``precision`` (their Monte Carlo part
   falls as 1/spp, the target's own does not), up to ``max_spp``. The
   estimate must fit better than the no-blur image by ``corner_z`` standard
   errors, or the status is ``undetermined``: the no-blur corner is a
   stationary point where Newton "converges" whatever the data say.
7. **Exposure.** With ``exposure="fit"`` (the default) every comparison of
   render and target first scales the render by one gain per channel
   (:func:`gains`: the ratio of sums for one render, least squares with a
   cross product for a pair), so that a target of another exposure than
   Mitsuba's (another renderer, a photo) is not read as a different blur.
   The lens directions are nearly orthogonal to the gain (defocus moves
   light, it does not add or remove it), so this costs little precision.
8. **Uncertainty.** The cluster jackknife (8x8-pixel clusters, for pixel
   filters that correlate neighbours; see :func:`covariance_pair`) of the
   last evaluation's estimating equation, from its two Jacobians and
   residuals; it includes the target's and the render's noise. Directions
   that the image does not determine get warnings naming the parameter and a
   large (possibly infinite) stderr.

Every solver step is compiled once per image shape (what is rendered, the
seeds and spp are array arguments, see ``thinlens.bridge``): the stages of a
fit and later fits in the same process reuse the compiled steps.

Monte Carlo noise and bias. A render with few samples has variance that
grows with the aperture, so the plain L2 loss ``E|I - T|^2 = |E I - T|^2 +
Var I`` prefers less blur. The fix here:

- least squares (Levenberg–Marquardt, Gauss–Newton): the refinement solves
  g(z) = J_b^T r_a + J_a^T r_b = 0 with r_a = I_a - T, r_b = I_b - T two
  independent renders (spp/8 each in the refinement, spp each in the final
  stage) and J_a, J_b their Jacobians: each residual
  meets only the other's Jacobian, so E g = 2 J̄^T (E I - T), zero at the
  noise-free optimum. Newton's step uses A = J_a^T J_b + J_b^T J_a, an
  unbiased estimate of 2 J̄^T J̄ (J_a^T J_a would add the Jacobian's noise
  variance and shorten every step);
- scalar minimisers (BFGS, Nelder–Mead): the loss mean((I_a - T)(I_b - T))
  with two independent half-spp renders, whose expectation is |E I - T|^2
  with no variance term.

``scripts/noise_bias.py`` measures both, before and after.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import warnings as warnings_module
import math
import time
from dataclasses import dataclass, field

import numpy as np

SOLVERS = ("levenberg-marquardt", "gauss-newton", "bfgs", "nelder-mead")
PARAMS = ("focus_dist", "defocus_angle")

#: Pixel blocks for the cluster-robust covariance (pixel filters correlate neighbours).
CLUSTER = 8


@dataclass
class FitResult:
    """The outcome of :func:`fit`, in world units and degrees.

    ``status``: ``converged``; ``undetermined`` (the image does not
    determine a parameter: a near-pinhole image, a single depth; the warnings
    say which); ``failed`` (the final stage did not converge).
    ``covariance``: 2x2 of (focus_dist, defocus_angle); ``gains``: the
    target / render exposure per channel (None with exposure fixed);
    ``blur_z``: score test of a depth-independent blur (another pixel filter;
    None where not run); ``corner_z``: standard errors by which the no-blur
    image fits worse than the estimate; ``precision``: the goal,
    ``precision_met``: whether both stderrs are within it, ``spp``: the final
    stage's samples per pixel; ``stages``: per stage (search, zoom, refine,
    final, corner, ...) its evaluations, renderer calls and seconds.

    ``history`` holds one entry per renderer evaluation: ``stage``,
    ``iteration`` (the solver's iteration in that stage, or the search's
    lens), ``kind`` (render, jacobian, pair, or corrected for a
    noise-corrected loss), ``params`` [focus_dist, defocus_angle], ``loss``
    (mean squared masked residual there), ``renders`` (renderer calls so far:
    a primal render or a Jacobian counts one each; the search's windows of
    one lens count one per seed), ``wall_time`` (seconds since the start) and,
    for an evaluation made by a solver step, ``estimate``: the solver's
    estimate after that step.
    """

    focus_dist: float
    defocus_angle: float
    focus_dist_stderr: float
    defocus_angle_stderr: float
    status: str
    message: str
    warnings: list = field(default_factory=list)
    covariance: list | None = None
    gains: list | None = None
    blur_z: float | None = None
    corner_z: float | None = None
    precision: float | None = None
    precision_met: bool = False
    spp: int = 0
    stages: list = field(default_factory=list)
    history: list = field(default_factory=list)
    renders: int = 0
    wall_time_s: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, path) -> None:
        """Write the result's fields as JSON, atomically."""
        import os
        import tempfile
        from pathlib import Path
        path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent or ".")
        with os.fdopen(fd, "w") as fh:
            json.dump(self.to_dict(), fh, indent=1, default=_json_default)
        os.replace(tmp, path)

    def summary(self) -> str:
        lines = [f"focus_dist    = {self.focus_dist:.6g} ± {self.focus_dist_stderr:.3g}",
                 f"defocus_angle = {self.defocus_angle:.6g} ± {self.defocus_angle_stderr:.3g} deg",
                 f"status: {self.status} ({self.message})",
                 f"renders: {self.renders}, wall time: {self.wall_time_s:.1f} s, final spp: {self.spp}"]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


# --------------------------------------------------------------------------
# Parameterisation
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Coords:
    """(focus_dist, defocus_angle) <-> (s, v) = (z_ref / focus_dist, log tan(angle / 2))."""

    z_ref: float

    def to_internal(self, focus_dist, defocus_angle):
        return np.array([self.z_ref / focus_dist, math.log(math.tan(math.radians(defocus_angle) / 2))])

    #: Box kept by clamping: focus_dist within 1e-6..1e6 z_ref, defocus_angle within ~1e-7..179.8 deg.
    S_MIN, S_MAX = 1e-6, 1e6
    V_MIN, V_MAX = -22.0, 6.0

    def dlens_dz(self, z) -> np.ndarray:
        """d(focus_dist, defocus_angle) / d(s, v) at z (inside the box), 2x2."""
        s, v = float(z[0]), float(z[1])
        return np.array([[-self.z_ref / s ** 2, 0.0],
                         [0.0, math.degrees(2 * math.exp(v) / (1 + math.exp(2 * v)))]])

    def to_lens_np(self, z):
        s = min(max(float(z[0]), self.S_MIN), self.S_MAX)
        v = min(max(float(z[1]), self.V_MIN), self.V_MAX)
        return float(self.z_ref / s), math.degrees(2 * math.atan(math.exp(v)))


# --------------------------------------------------------------------------
# What the scene needs
# --------------------------------------------------------------------------

def scene_depths(scene, n: int = 48) -> np.ndarray:
    """Camera-axis depths of the surfaces seen by pinhole rays through an n x n grid (misses dropped)."""
    import drjit as dr
    import mitsuba as mi
    from .render import sensor_of
    s = sensor_of(scene)
    u = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(u, u)
    pos = mi.Point2f(mi.Float(x.ravel().astype(np.float32)), mi.Float(y.ravel().astype(np.float32)))
    with dr.suspend_grad():
        near_p = s.near_point(pos)
        d = dr.normalize(mi.Vector3f(near_p))
        ray = mi.Ray3f(s.to_world @ mi.Point3f(0.0), s.to_world @ d)
        si = scene.ray_intersect(ray)
        z = np.array(si.t * d.z)
        valid = np.array(si.is_valid())
    return z[valid & np.isfinite(z)]


def choose_integrator(scene, *, spp: int = 4, size: int = 24):
    """The cheapest integrator that renders this scene's image exactly as its own; and why.

    Candidates are checked by rendering a small crop-free version with the
    same seed; the scene's integrator is kept unless a candidate's image is
    the same to float rounding. Today's candidate: ``direct`` with no BSDF
    samples when every emitter is a delta light (a BSDF sample can never hit
    one, so those samples only cost time).
    """
    import mitsuba as mi
    from .render import get_lens, render
    from .scenes import camera_dict, with_sensor
    integ = scene.integrator()
    name = integ.class_name()
    if name != "DirectIntegrator":
        return integ, f"{name} (the scene's own)"
    emitters = scene.emitters()
    delta = [e.is_delta_light() if hasattr(e, "is_delta_light") else
             bool(int(e.flags()) & int(mi.EmitterFlags.Delta)) for e in emitters]
    if not emitters or not all(delta):
        return integ, f"{name} (the scene's own)"
    props = str(integ)
    emitter_samples = 1
    for line in props.splitlines():
        if "emitter_samples" in line:
            emitter_samples = int(line.split("=")[1].strip(" ,"))
    if "bsdf_samples = 0" in props:
        return integ, f"{name} (the scene's own, already without BSDF samples)"
    cheap = mi.load_dict({"type": "direct", "emitter_samples": emitter_samples, "bsdf_samples": 0})
    small = with_sensor(scene, camera_dict(scene, defocus_angle=max(get_lens(scene)[1], 1.0),
                                           film={"type": "hdrfilm", "width": size, "height": size},
                                           sampler={"type": "independent", "sample_count": spp}))
    ref = render(small, seed=11)
    alt = render(small, seed=11, integrator=cheap)
    if np.abs(ref - alt).max() <= 1e-5 * max(1.0, float(np.abs(ref).max())):
        return cheap, "direct with bsdf_samples=0 (all emitters are delta lights; same image checked by rendering)"
    return integ, f"{name} (the scene's own; the cheaper candidate rendered differently)"


# --------------------------------------------------------------------------
# Levels: the scene and target at a resolution
# --------------------------------------------------------------------------

def gains(imgs, target, weight, xp=np):
    """Per-channel gain between renders and the target (the exposure nuisance), shape (C,).

    ``imgs``: one render (H, W, C) or two independent ones (2, H, W, C);
    ``weight`` (H, W, 1) 0/1. One render: the ratio of masked sums
    sum(w T) / sum(w I), which the render's noise does not bias (least squares
    would: sum(I^2) carries the noise variance) and which barely depends on the
    lens (defocus moves light about, it does not add or remove it). Two
    renders: least squares, sum(w T (I_a + I_b) / 2) / sum(w I_a I_b), whose
    denominator's expectation |E I|^2 carries no noise variance. A channel
    without signal keeps gain 1. ``xp``: numpy, or jax.numpy inside the objectives.
    """
    if imgs.ndim == 4:
        num = xp.sum(weight * target * (imgs[0] + imgs[1]), axis=(0, 1)) * 0.5
        den = xp.sum(weight * imgs[0] * imgs[1], axis=(0, 1))
    else:
        num = xp.sum(weight * target, axis=(0, 1))
        den = xp.sum(weight * imgs, axis=(0, 1))
    ok = den > 1e-30 * xp.maximum(xp.abs(num), 1e-300)
    return xp.where(ok & (num > 0), num / xp.where(ok, den, 1.0), 1.0)


#: ``exposure`` values of :func:`fit`: "fit" makes one gain per channel between render and target
#: a nuisance parameter (profiled out at every evaluation, see :func:`gains`); "fixed" takes the
#: render's radiometry as the target's.
EXPOSURES = ("fit", "fixed")


@dataclass
class Level:
    scene: object
    target: np.ndarray      # (h, w, c) float64, masked pixels zero
    weight: np.ndarray      # (h, w, 1) float64, 1 for used pixels, 0 otherwise
    factor: int
    fit_gain: bool = True   # exposure="fit"

    @property
    def n_used(self) -> float:
        return float(self.weight.sum()) * self.target.shape[-1]

    def gain(self, imgs) -> np.ndarray:
        """:func:`gains` of one render or a pair (ones with exposure fixed)."""
        if not self.fit_gain:
            return np.ones(self.target.shape[-1])
        return gains(np.asarray(imgs, dtype=np.float64), self.target, self.weight)

    def residual(self, imgs) -> np.ndarray:
        """Masked residual(s) g I - T of one render (H, W, C) or a pair (2, H, W, C), g = :meth:`gain`."""
        imgs = np.asarray(imgs, dtype=np.float64)
        return (self.gain(imgs) * imgs - self.target) * self.weight


# --------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------

class _Run:
    """Book-keeping shared by all stages: renderer calls, history, time, progress, the last evaluation."""

    def __init__(self, progress: bool, jackknife: bool = True):
        self.t0 = time.perf_counter()
        self.jackknife = jackknife
        self.renders = 0
        self.history = []
        self.stage = ""
        self.iteration = 0
        self.bar = None
        self.last = None  # (kind, (f, a), images, jacobians or None) of the latest renderer call
        self._last_arrays = None
        self.step_start = 0  # history index of the current solver step's first evaluation

    def counter(self, level: Level):
        """Host-side hook of the bridge: every renderer call becomes a history entry."""
        def count(kind, params, imgs, jacs=None):
            self.renders += 2 if kind == "pair" else 1
            r = level.residual(imgs)
            r = r.mean(axis=0) if kind == "pair" else r
            self.log(kind, params, float(np.sum(r * r) / level.n_used))
            self.last = (kind, params, imgs, jacs)
            self._last_arrays = None
        return count

    def _pair(self, level: Level):
        """:func:`_pair_arrays` of the latest call if it was a pair with Jacobians (else None), built once per call."""
        if self.last is None or self.last[0] != "pair" or self.last[3] is None:
            return None
        if self._last_arrays is None:
            self._last_arrays = _pair_arrays(self.last[3], self.last[2], level.target, level.weight,
                                             gain=level.gain(self.last[2]))
        return self._last_arrays

    def pair_covariance(self, level: Level, at):
        """:func:`covariance_pair` of the latest call if it was a pair with Jacobians (else None), at the lens ``at``.

        ``at`` (focus_dist, defocus_angle): where the covariance is for -- the
        one-step estimate lies a Newton step from the evaluated lens, and the
        estimating function's cluster terms are carried there to first order.
        """
        arrays = self._pair(level)
        if arrays is None:
            return None
        step = np.asarray(at, dtype=np.float64) - np.asarray(self.last[1], dtype=np.float64)
        return _covariance_of_pair(*arrays, step=step, jackknife=self.jackknife)

    def pair_loss(self, level: Level):
        """The latest pair call's corrected loss, its Monte Carlo variance and Newton decrement (else None).

        Loss L = mean((I_a - T)(I_b - T)) (no variance term). Its variance,
        per pixel m^2 (s_a^2 + s_b^2) + s_a^2 s_b^2 with m the mean residual,
        is estimated from m ~ (r_a + r_b) / 2 and s_a^2 + s_b^2 ~ (r_a - r_b)^2.
        The decrement g^T A^+ g / 2 (per pixel) of the estimating equation is
        the loss reduction that Newton's quadratic model predicts to the root.
        """
        arrays = self._pair(level)
        if arrays is None:
            return None
        Ja, Jb, ra, rb = arrays
        n = level.n_used
        d2 = (ra - rb) ** 2
        var = float(np.sum(0.25 * (ra + rb) ** 2 * d2 + 0.25 * d2 ** 2)) / n ** 2
        g = np.einsum("hwck,hwc->k", Jb, ra) + np.einsum("hwck,hwc->k", Ja, rb)
        A = np.einsum("hwck,hwcl->kl", Ja, Jb)
        lam, vec = np.linalg.eigh(A + A.T)
        inv = np.where(lam > 1e-12 * max(float(lam.max()), 1e-300), 1.0 / np.where(lam > 0, lam, 1.0), 0.0)
        decrement = 0.5 * float(g @ (vec * inv) @ vec.T @ g) / n
        return float(np.sum(ra * rb)) / n, var, decrement

    def noise_covariance(self, level: Level):
        """:func:`_noise_covariance` of the latest call if it was a pair with Jacobians (else None)."""
        arrays = self._pair(level)
        return None if arrays is None else _noise_covariance(*arrays)

    def pair_terms(self, level: Level):
        """Per-pixel terms (H, W) of the latest pair call's corrected loss: sum over channels of r_a r_b (else None)."""
        arrays = self._pair(level)
        return None if arrays is None else (arrays[2] * arrays[3]).sum(axis=-1)

    def log(self, kind, params, loss):
        self.history.append(dict(stage=self.stage, iteration=int(self.iteration), kind=kind,
                                 params=[float(params[0]), float(params[1])], loss=float(loss),
                                 renders=int(self.renders), wall_time=float(time.perf_counter() - self.t0)))

    def step_started(self):
        self.step_start = len(self.history)

    def step_done(self, params):
        """A solver step ended at the estimate ``params`` (lens): its evaluations carry it."""
        for e in self.history[self.step_start:]:
            e["estimate"] = [float(params[0]), float(params[1])]
        self.step_start = len(self.history)
        self.iteration += 1
        if self.bar is not None:
            loss = self.history[-1]["loss"] if self.history else float("nan")
            self.bar.set_postfix_str(f"{self.stage}: f={params[0]:.4g} a={params[1]:.4g} loss={loss:.3g}")
            self.bar.update(1)


def _seeds(seed: int, k: int) -> int:
    import mitsuba as mi
    return int(mi.sample_tea_32(int(seed) & 0xFFFFFFFF, k)[0])


#: Levenberg-Marquardt's initial trust-region step size, 1 / lambda_0, for residuals scaled so
#: that J^T J has trace ~2 (see _scale). optimistix starts at lambda_0 = 1, which damps the weak
#: direction of the valley of equal blur: the coarse stage crawled and used all its iterations.
#: lambda_0 = 1e-3 (near Gauss-Newton from the first step) threw fits from a poor init, (8, 1)
#: for a truth of (4.5, 2.5) in scripts/error_vs_time.py, out to focus_dist 160; 0.1 keeps that
#: fit and most of the speed.
LM_STEP0 = 10.0


def _optimistix_solver(name, rtol, atol):
    import optimistix as optx
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gauss-newton":
        # A truncated-SVD least-squares solve: no step along directions the image does not
        # determine (a single plane, a near-pinhole), where plain Gauss-Newton jumps off.
        import lineax as lx
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.SVD(rcond=1e-3))
    if name == "newton":  # root finding, for the estimating equation of the unbiased refinement
        import lineax as lx
        return optx.Newton(rtol=rtol, atol=atol, linear_solver=lx.SVD(rcond=1e-3))
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "nelder-mead":
        return optx.NelderMead(rtol=rtol, atol=atol)
    raise ValueError(f"solver: unknown value {name!r}; expected one of {', '.join(SOLVERS)}")


# --------------------------------------------------------------------------
# Objectives: pure functions of (z, args); what is rendered is data in args
# --------------------------------------------------------------------------
#
# args = (ctl, z_ref, target, weight, k, fit_gain): ctl the bridge's control array (renderer
# handle, seeds, spp), k the normalisation (1 / sqrt(pixels) / scale for residuals,
# 1 / (pixels * scale^2) for losses), fit_gain whether the exposure is profiled out (gains). Being module-level functions of array
# arguments, each is traced and compiled once per image shape and solver: the
# stages of a fit, and successive fits, reuse the compiled solver step.

def _to_lens(z, z_ref):
    """JAX: internal (s, v) -> [focus_dist, defocus_angle], clamped into the valid box (see Coords)."""
    import jax.numpy as jnp
    s = jnp.clip(z[0], Coords.S_MIN, Coords.S_MAX)
    v = jnp.clip(z[1], Coords.V_MIN, Coords.V_MAX)
    return jnp.stack([z_ref / s, jnp.degrees(2.0 * jnp.arctan(jnp.exp(v)))])


def _gain_jnp(imgs, target, weight, fit_gain):
    import jax.numpy as jnp
    return jnp.where(fit_gain, gains(imgs, target, weight, jnp), 1.0)


def _residual_single(z, args):
    """Least squares on one render, g I(z) - T (g: :func:`gains`, differentiated through); its derivative
    from the Jacobian seed in ctl."""
    import jax.numpy as jnp
    from . import bridge
    ctl, z_ref, target, weight, k, fit_gain = args
    img = bridge.image(_to_lens(z, z_ref), ctl, target.shape).astype(jnp.float64)
    return (_gain_jnp(img, target, weight, fit_gain) * img - target) * weight * k, None


@functools.cache
def _estimating():
    """The estimating equation of the unbiased refinement, as a JAX function of (z, args) for optimistix.Newton.

    g(z) = J_b^T r_a + J_a^T r_b (internal coordinates, normalised by k), with
    r_a = I_a - T, r_b = I_b - T two independent renders and J_a, J_b their
    Jacobians: each residual meets only the other's Jacobian, so E g = 2 J̄^T
    (E I - T), zero at the noise-free optimum whatever the render noise. Its
    derivative, returned by the custom JVP, is A = J_a^T J_b + J_b^T J_a (the
    derivative of g with each Jacobian held fixed), an unbiased estimate of
    2 J̄^T J̄; unlike J_a^T J_a + J_b^T J_b it carries no noise variance, which
    would shorten every Newton step. Negative eigenvalues (noise, in a
    direction the image does not determine) are set to zero, so that the
    truncated-SVD solve takes no step there. Jacobian entries are clipped
    first (see CAP).

    With the exposure fitted, the renders and Jacobians are scaled by the
    pair's per-channel gain (:func:`gains`) before all this: the root is then
    that of the joint problem in lens and gain. A leaves out the gain's own
    derivative; the lens directions are nearly orthogonal to the gain's
    (defocus conserves light: projecting the gain out of J raises the lens
    standard errors by 0.02-1.9% on the examples, ``scripts/target_mismatch.py``), so
    Newton's convergence and the covariance barely notice.
    """
    import jax
    import jax.numpy as jnp
    from . import bridge

    def parts(z, args):
        ctl, z_ref, target, weight, k, fit_gain = args
        imgs, jacs = bridge.pair_data(_to_lens(z, z_ref), ctl, target.shape)
        imgs = imgs.astype(jnp.float64)
        gain = _gain_jnp(imgs, target, weight, fit_gain)  # the exposure, profiled out (its own
        imgs = imgs * gain                                # derivative is left out of A: see _estimating)
        dl = jax.jacfwd(_to_lens)(z, z_ref)  # d lens / d z
        jacs = jacs.astype(jnp.float64) * (weight[..., None] * gain[:, None])[None]
        # the cap on the host: numpy's quantile partitions where XLA's sorts (a large part of each step)
        cap = jax.pure_callback(_cap, jax.ShapeDtypeStruct((2,), jnp.float64), jacs, vmap_method="sequential")
        Jz = jnp.einsum("ihwck,kl->ihwcl", jnp.clip(jacs, -cap, cap), dl)
        r = (imgs - target[None]) * weight[None]
        g = (jnp.einsum("hwck,hwc->k", Jz[1], r[0]) + jnp.einsum("hwck,hwc->k", Jz[0], r[1])) * k
        A = jnp.einsum("hwck,hwcl->kl", Jz[0], Jz[1]) * k
        lam, vec = jnp.linalg.eigh(A + A.T)
        return g, (vec * jnp.maximum(lam, 0.0)) @ vec.T

    @jax.custom_jvp
    def g(z, args):
        return parts(z, args)[0]

    @g.defjvp
    def g_jvp(primals, tangents):
        (z, args), (t, _) = primals, tangents
        val, A = parts(z, args)
        return val, A @ t

    def fn(z, args):
        return g(z, args), None
    return fn


def _loss_corrected(z, args):
    """mean((I_a - T)(I_b - T)): expectation |E I - T|^2, no variance term."""
    import jax.numpy as jnp
    from . import bridge
    ctl, z_ref, target, weight, k, fit_gain = args
    imgs = bridge.image_pair(_to_lens(z, z_ref), ctl, target.shape).astype(jnp.float64)
    r = (_gain_jnp(imgs, target, weight, fit_gain) * imgs - target[None]) * weight[None]
    return jnp.sum(r[0] * r[1]) * k, None


def _loss_plain(z, args):
    """mean((I - T)^2) of one render (biased towards less blur at low spp; for comparison)."""
    import jax.numpy as jnp
    from . import bridge
    ctl, z_ref, target, weight, k, fit_gain = args
    img = bridge.image(_to_lens(z, z_ref), ctl, target.shape).astype(jnp.float64)
    r = (_gain_jnp(img, target, weight, fit_gain) * img - target) * weight
    return jnp.sum(r * r) * k, None


@functools.cache
def _jitted_step():
    """One optimistix step and its termination test, compiled once per (solver, objective, shapes)."""
    import equinox as eqx

    @eqx.filter_jit
    def step(solver, fn, y, args, state):
        y, state, _ = solver.step(fn, y, args, {}, state, frozenset())
        done, result = solver.terminate(fn, y, args, {}, state, frozenset())
        return y, state, done, result
    return step


_INIT_STATIC: dict = {}


def _reuse_static(state, key):
    """The solver's initial state with the non-array part of the first one built for ``key``.

    optimistix's initial state holds a closure-converted jaxpr that compares by
    identity, so every fresh ``init`` would miss the jit cache of the step
    and recompile it; the structure is the same for the same solver, objective
    and shapes, and reusing the first one's lets every stage share one compiled step.
    """
    import equinox as eqx
    dynamic, static = eqx.partition(state, eqx.is_array)
    static = _INIT_STATIC.setdefault(key, static)
    return eqx.combine(dynamic, static)


def _solve(name, fn, z0, args, *, max_steps, rtol, atol, run: _Run, stage: str, coords: Coords, settled,
           max_move=None):
    """Manual optimistix stepping, one history entry per iteration. Returns (z, ok, message).

    ``settled(y_prev, y)`` ends the stage when it returns True: optimistix's own
    test compares residuals pixel by pixel, which float32 renders never settle
    to, and a trust-region solver that rejects every step at the float32
    optimum never tests at all. Four rejected steps in a row end it too.

    Nelder-Mead's iterate is its best vertex, which stays where it is through
    every step that only contracts the others; a test of its step would end
    the stage at any such step, wherever the simplex is. Its test is given the
    simplex instead, ``settled(far, best)`` with ``far`` the vertex farthest
    from the best: the stage ends when the whole simplex lies within the
    step the test allows (or by optimistix's own test of its vertices and values).
    """
    import jax
    import jax.numpy as jnp
    import optimistix as optx
    solver = _optimistix_solver(name, rtol, atol)
    step = _jitted_step()
    y = jnp.asarray(z0, dtype=jnp.float64)
    run.step_started()
    f_struct, aux_struct = jax.eval_shape(lambda y: fn(y, args), y)
    state = _reuse_static(solver.init(fn, y, args, {}, f_struct, aux_struct, frozenset()),
                          (name, rtol, atol, fn, jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), args)))
    if name == "levenberg-marquardt":
        import equinox as eqx
        state = eqx.tree_at(lambda s: s.search_state.step_size, state,
                            jnp.asarray(LM_STEP0, dtype=state.search_state.step_size.dtype))
    result = optx.RESULTS.successful
    done = False
    run.stage, run.iteration = stage, 0
    rejected = 0
    for it in range(max_steps):
        y_prev = np.asarray(y)
        y, state, done, result = step(solver, fn, y, args, state)
        y_np = np.asarray(y)
        if max_move is not None and np.all(np.isfinite(y_np)):
            # Newton has no damping of its own: a step longer than max_move (internal units)
            # is shortened to it, so that one noisy Jacobian cannot throw the iterate away.
            d = _dist(y_np, y_prev)
            if d > max_move:
                y_np = y_prev + (y_np - y_prev) * (max_move / d)
                y = jnp.asarray(y_np)
        if not bool(np.all(np.isfinite(y_np))):
            return y_prev, False, f"{stage}: {name} produced a non-finite iterate (kept the last finite one)"
        run.step_done(coords.to_lens_np(y_np))
        if name == "nelder-mead":
            vertices = np.asarray(state.simplex, dtype=np.float64)
            far = vertices[int(np.argmax([_dist(v, y_np) for v in vertices]))]
            if bool(done) or settled(far, y_np):
                done, result = True, optx.RESULTS.successful
                break
            continue
        rejected = rejected + 1 if np.array_equal(y_np, y_prev) else 0
        if bool(done) or rejected >= 4 or (rejected == 0 and settled(y_prev, y_np)):
            done, result = True, optx.RESULTS.successful
            break
    if not bool(done):
        return np.asarray(y), False, f"{stage}: {name} stopped after {max_steps} iterations without converging"
    if result != optx.RESULTS.successful:
        return np.asarray(y), False, f"{stage}: {name}: {optx.RESULTS[result]}"
    return np.asarray(y), True, f"{stage}: {name} converged in {it + 1} iterations"


def _dist(a, b) -> float:
    """Largest coordinate difference of two points in internal units (relative inverse focus, log tan)."""
    return float(np.max(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))))


def _moved_less_than(xtol, times=2):
    """A ``settled`` test: the iterate moved less than ``xtol`` (internal units) ``times`` steps in a row."""
    count = [0]

    def settled(y_prev, y):
        count[0] = count[0] + 1 if _dist(y, y_prev) < xtol else 0
        return count[0] >= times
    return settled


#: Two iterates closer than this (internal units: relative inverse focus, log tan) are one root.
SAME_ROOT = 5e-2


def _within_noise(run: _Run, level: Level, coords: Coords, frac: float, xtol=1e-5, window=4, band=1.0,
                  one_step=0.0, floor=None, ends=(), near=SAME_ROOT):
    """A ``settled`` test for the paired Newton stages, from the Monte Carlo covariance of the last evaluation.

    The standard errors here are the noise's alone (:func:`_noise_covariance`):
    far from the root the sandwich also carries the misfit's spread. Settled
    when the last step moved both parameters by less than ``frac`` of
    their standard errors; when the iterate comes back to within ``frac``
    standard errors of where it was two steps before; or when the last
    ``window`` iterates stay within ``band`` standard errors: with fixed seeds
    the render is piecewise constant in the lens (samples cross silhouettes),
    and Newton may circle its root within the noise instead of landing on it
    (a two-cycle, on spheres.xml at spp/4); the mean of the last two, or of
    the window's, iterates (internal units) is then left in ``settled.mean``
    as the stage's result.

    ``one_step`` > 0: the stage ends at its first step that moves both
    parameters by less than ``one_step`` standard errors (``frac`` is then
    not used), and the point that step reaches is the result. This is the
    one-step estimator (Le Cam): from a point already within a few standard
    errors of the root, one Newton step of an unbiased estimating equation has
    the root's first-order error, and what it leaves is second order in the
    step (at a few standard errors of a fraction of a percent, far below one
    standard error). The evaluation that would only confirm it is saved; a
    longer step (the stage started further out) is taken and tested again
    from where it lands.

    ``floor`` (:meth:`_Run.pair_loss`) of the best candidate so far, at the
    same seeds: after its first evaluation a candidate that cannot reach it
    (:func:`_hopeless`) ends its stage, and one whose iterate comes within
    ``near`` (internal units) of an earlier candidate's root in ``ends`` is
    that candidate (one basin at full resolution, two ends at the coarse
    level); ``settled.dropped`` then says why.
    """
    seen, seen_z = [], []

    def settled(y_prev, y):
        a, b = np.array(coords.to_lens_np(y_prev)), np.array(coords.to_lens_np(y))
        seen.append(b)
        seen_z.append(np.asarray(y, dtype=np.float64))
        if len(seen) == 1 and floor is not None and _hopeless(run.pair_loss(level), floor):
            settled.dropped = "its Newton model cannot reach the best loss so far"
            return True
        if any(_dist(y, e) < near for e in ends):
            settled.dropped = "it went to the root of an earlier candidate"
            return True
        if _dist(y, y_prev) < xtol:
            return True
        cov = run.noise_covariance(level)
        if cov is None:
            return False
        se = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(2, np.inf)
        if np.all(np.abs(b - a) < (one_step if one_step > 0 else frac) * se):
            return True
        if len(seen) >= 3 and np.all(np.abs(seen[-1] - seen[-3]) < frac * se):
            # back where it was two steps ago: a two-cycle around the root (fixed seeds make the
            # render piecewise constant); the root lies between its two points
            settled.mean = np.mean(seen_z[-2:], axis=0)
            return True
        recent = np.array(seen[-window:])
        if len(recent) == window and bool(np.all(np.ptp(recent, axis=0) < band * se)):
            settled.mean = np.mean(seen_z[-window:], axis=0)
            return True
        return False
    settled.mean = None
    settled.dropped = None
    return settled


#: A further candidate is dropped at its first evaluation when even the loss its Newton model
#: predicts at its root exceeds the best refined candidate's by DROP_SE Monte Carlo standard
#: errors of the difference and by the ratio DROP_RATIO (the ratio keeps twins, whose losses
#: differ by a few percent, when a target from another renderer leaves a large common misfit).
DROP_RATIO, DROP_SE = 1.25, 3.0


def _hopeless(this, floor) -> bool:
    """Whether a candidate's pair loss ``this`` (see _Run.pair_loss) cannot come down to ``floor``."""
    if this is None or floor is None:
        return False
    loss, var, decrement = this
    best, best_var, _ = floor
    optimistic = loss - decrement
    return optimistic - best > DROP_SE * math.sqrt(var + best_var) and optimistic > DROP_RATIO * max(best, 0.0)


def _rgb_scene(scene, target):
    """The scene and target with an RGB film where the scene's film stores RGBA (the target's alpha dropped too).

    The fit compares colour: the lens Jacobian's one-trace path and its edge term
    are RGB, and alpha carries no blur that the colour does not. Shapes, emitters,
    pose, sampler and pixel filter are the scene's; other pixel formats are refused.
    """
    from .render import pixel_format, sensor_of
    from .scenes import camera_dict, with_sensor
    film = sensor_of(scene).film()
    fmt = pixel_format(film).get("pixel_format", "rgb")  # {} for another film than hdrfilm: left as it is
    if fmt == "rgb":
        return scene, target
    if fmt != "rgba":
        raise ValueError(f"film: pixel_format {fmt!r}: fit() works on colour films (rgb or rgba)")
    (w, h), (cw, ch), (ox, oy) = film.size(), film.crop_size(), film.crop_offset()
    d = {"type": "hdrfilm", "width": int(w), "height": int(h), "rfilter": film.rfilter(), "pixel_format": "rgb",
         "sample_border": "sample_border = 1" in str(film)}
    if (cw, ch) != (w, h):
        d.update(crop_offset_x=int(ox), crop_offset_y=int(oy), crop_width=int(cw), crop_height=int(ch))
    t = np.asarray(target)
    return with_sensor(scene, camera_dict(scene, film=d)), (t[..., :3] if t.ndim == 3 and t.shape[-1] == 4 else t)


def _check_target(scene, target, mask, warnings):
    from .render import film_size, sensor_of
    t = np.asarray(target, dtype=np.float64)
    if t.ndim == 2:
        t = t[..., None]
    h, w = film_size(scene)
    if t.ndim != 3 or t.shape[:2] != (h, w):
        raise ValueError(f"target: size {t.shape[1] if t.ndim > 1 else '?'}x{t.shape[0]} (WxH) does not match "
                         f"the film's {w}x{h}")
    channels = int(sensor_of(scene).film().base_channels_count())
    if t.shape[-1] not in (1, channels):
        raise ValueError(f"target: {t.shape[-1]} channels, where the film renders {channels} (or give one channel)")
    weight = np.ones((h, w, 1))
    if mask is not None:
        m = np.asarray(mask)
        if m.shape[:2] != (h, w):
            raise ValueError(f"mask: shape {m.shape} does not match the film's {h}x{w} (HxW)")
        weight *= (m.reshape(h, w, -1).astype(bool).all(axis=-1, keepdims=True))
    bad = ~np.all(np.isfinite(t), axis=-1, keepdims=True)
    if bad.any():
        frac = bad.mean()
        if frac > 0.5:
            raise ValueError(f"target: {100 * frac:.0f}% of its pixels are NaN or Inf")
        warnings.append(f"target: {int(bad.sum())} NaN/Inf pixels masked out")
        weight = weight * ~bad
        t = np.where(bad, 0.0, t)
    hot = _hot_pixels(t, weight)
    if hot.any():
        warnings.append(f"target: {int(hot.sum())} hot pixels (over 10x their neighbourhood) masked out")
        weight = weight * ~hot[..., None]
    if weight.sum() < 16:
        raise ValueError(f"target: only {int(weight.sum())} usable pixels")
    used = t[np.broadcast_to(weight > 0, t.shape)]
    if float(used.max() - used.min()) <= 1e-6 * max(1.0, float(np.abs(used).max())):
        raise ValueError(f"target: constant image (value {float(used.mean()):.6g}): nothing to fit")
    return t * weight, weight


def _hot_pixels(t, weight, factor=10.0):
    """Pixels brighter than ``factor`` times both the median of their 8 neighbours and the 90th percentile.

    Fireflies of a photo or a renderer: no lens blur makes one pixel ten times
    its surroundings, and left in, a few of them drag a least-squares fit.
    """
    h, w = t.shape[:2]
    lum = t.max(axis=-1)
    valid = weight[..., 0] > 0
    pad = np.pad(np.where(valid, lum, np.nan), 1, constant_values=np.nan)
    neigh = np.stack([pad[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx])
    with np.errstate(all="ignore"), warnings_module.catch_warnings():
        warnings_module.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(neigh, axis=0)
    ref = np.maximum(np.nan_to_num(med, nan=0.0), np.percentile(lum[valid], 90))
    return valid & (lum > factor * ref) & (lum > 0)


def _check_init(init):
    from .sensor import check_defocus_angle, check_focus_dist
    if init is None:
        return None
    try:
        f, a = (float(x) for x in init)
    except (TypeError, ValueError):
        raise ValueError(f"init: expected (focus_dist, defocus_angle), got {init!r}") from None
    check_focus_dist(f)
    check_defocus_angle(a)
    if a <= 0:
        raise ValueError(f"init: defocus_angle must be > 0 to start a fit (got {a!r}); "
                         "a pinhole has no blur to fit")
    return f, a


def _corrected_loss(level, spp, seeds, lens, integrator):
    """mean((I_a - T)(I_b - T)) at half spp each, and its per-pixel terms (for a standard error)."""
    from .render import render
    f, a = lens
    ra, rb = level.residual([render(level.scene, focus_dist=f, defocus_angle=a, spp=max(1, spp // 2), seed=sd,
                                    integrator=integrator) for sd in seeds])
    terms = (ra * rb).sum(axis=-1)
    return float(terms.sum() / level.n_used), terms


def _rank(level, zs, spp, seed, k, coords, integrator, run):
    """Candidates sorted by the noise-corrected loss (common seeds): [(loss, z, per-pixel terms)]."""
    seeds = (_seeds(seed, 2 * k), _seeds(seed, 2 * k + 1))
    out = []
    for z in zs:
        loss, terms = _corrected_loss(level, spp, seeds, coords.to_lens_np(z), integrator)
        run.renders += 2
        out.append((loss, z, terms))
    out.sort(key=lambda r: r[0])
    return out


#: Two refined candidates whose corrected losses differ by less than AMBIGUOUS standard errors
#: of the difference are within noise: the fit warns that the runner-up is not ruled out.
AMBIGUOUS = 3.0


def _rank_gap(ranked, level) -> float:
    """(loss of the runner-up - loss of the best) / its Monte Carlo standard error (pixel clusters), for :func:`_rank`'s output."""
    (l0, _, t0), (l1, _, t1) = ranked[0], ranked[1]
    se = math.sqrt(float(np.sum(_cluster_sums((t1 - t0)[..., None]) ** 2))) / level.n_used
    return (l1 - l0) / se if se > 0 else math.inf


def _cluster_sums(x: np.ndarray, k: int = CLUSTER) -> np.ndarray:
    """Sum an (H, W, ...) array over k x k pixel blocks (edge blocks partial)."""
    h, w = x.shape[:2]
    hp, wp = -(-h // k) * k, -(-w // k) * k
    pad = np.zeros((hp, wp) + x.shape[2:])
    pad[:h, :w] = x
    return pad.reshape(hp // k, k, wp // k, k, *x.shape[2:]).sum(axis=(1, 3)).reshape(-1, *x.shape[2:])


def covariance(jac: np.ndarray, resid: np.ndarray, weight: np.ndarray, jac2: np.ndarray | None = None) -> np.ndarray:
    """Cluster-robust sandwich covariance of (focus_dist, defocus_angle) from J (H,W,C,2) and r (H,W,C).

    The estimating equation is J_b^T r_a = 0 with a Monte Carlo Jacobian J_b:
    the "meat" sum_c (J_c^T r_c)(J_c^T r_c)^T with that noisy J carries the
    Jacobian's own noise times the residual's; the "bread" must be the
    expected J^T J, which ``jac2`` (an independent Jacobian) gives without the
    upward bias of J^T J (E[J^T J] = J̄^T J̄ + Var J, which would shrink the
    covariance).
    """
    J = jac * weight[..., None]
    r = resid * weight
    if jac2 is None:
        A = np.einsum("hwck,hwcl->kl", J, J)
    else:
        J2 = jac2 * weight[..., None]
        A = np.einsum("hwck,hwcl->kl", J, J2)
        A = 0.5 * (A + A.T)
    g = _cluster_sums(np.einsum("hwck,hwc->hwk", J, r))
    return _sandwich(A, g.T @ g)


#: Jacobian entries beyond CAP times their CAP_QUANTILE quantile (per parameter, over pixels) are clipped
#: in the estimating equation: the edge term's rare heavy samples (a few pixels at 1e3 times the
#: typical derivative) would otherwise rule Newton's matrix and the covariance. The root stays
#: unbiased: any Jacobian independent of the residual it meets gives E g = 0 at the optimum.
CAP, CAP_QUANTILE = 10.0, 0.99
#: The quantile is taken over every CAP_STRIDE-th entry (a sort of all of them costs a noticeable
#: part of a Newton step; a loose threshold needs no more).
CAP_STRIDE = 7


def _cap(jacs) -> np.ndarray:
    """The clipping threshold per parameter of Jacobians ``jacs`` (..., 2): CAP times the CAP_QUANTILE quantile of |jacs|
    (over every CAP_STRIDE-th entry). Also called from the JAX estimating equation, as a host callback."""
    return CAP * np.quantile(np.abs(np.asarray(jacs).reshape(-1, 2)[::CAP_STRIDE]), CAP_QUANTILE, axis=0).astype(np.float64)


def _pair_arrays(jacs, imgs, target, weight, gain=None):
    """(J_a, J_b, r_a, r_b) of a pair evaluation, float64, masked; the Jacobians clipped (see CAP).

    ``gain`` (C,): the exposure (:func:`gains`), applied to renders and Jacobians (None: 1).
    """
    w = weight[None, ..., None] if gain is None else (weight[..., None] * np.asarray(gain)[:, None])[None]
    J = np.multiply(np.asarray(jacs)[:2], w, dtype=np.float64)
    cap = _cap(J)
    np.clip(J, -cap, cap, out=J)
    r = np.multiply(np.asarray(imgs)[:2], 1.0 if gain is None else np.asarray(gain), dtype=np.float64)
    r -= target[None]
    r *= weight[None]
    return J[0], J[1], r[0], r[1]


def _pixel_outer(Ja: np.ndarray, Jb: np.ndarray) -> np.ndarray:
    """sum_c Ja[h, w, c, k] Jb[h, w, c, l], (H, W, 2, 2): four products, faster than np.einsum's generic loop."""
    out = np.empty(Ja.shape[:2] + (2, 2))
    for k in (0, 1):
        for m in (0, 1):
            out[..., k, m] = np.sum(Ja[..., k] * Jb[..., m], axis=-1)
    return out


def covariance_pair(jacs: np.ndarray, imgs: np.ndarray, target: np.ndarray, weight: np.ndarray, step=None,
                    gain=None, jackknife=True):
    """Sandwich covariance for the paired estimating equation J_b^T r_a + J_a^T r_b = 0.

    ``jacs`` (2, H, W, C, 2) and ``imgs`` (2, H, W, C) from two independent
    renders a, b at one lens. The bread J_a^T J_b + J_b^T J_a is the derivative
    of the estimating function and, the two Jacobians being independent, an
    unbiased estimate of 2 J̄^T J̄; the meat sums the estimating function over
    pixel clusters. Jacobian entries are clipped as in the estimating equation
    (see CAP). Returns (cov, gram) with gram = sym(J_a^T J_b), an unbiased J̄^T J̄.
    ``step`` (lens units): the covariance at the evaluated lens plus ``step``;
    each cluster's term g_c is carried there to first order, g_c + A_c step
    (after an accepted Newton step their sum is then ~0). Evaluated off the
    root, the terms also carry the systematic residual J (lens - root), whose
    spread over clusters would inflate the covariance (noticeably at 64x48,
    48 clusters, for a step of a few standard errors).

    The covariance is the cluster jackknife (leave one cluster out, one Newton
    step each: d_c = (A - A_c)^-1 g_c; cov = (G-1)/G sum (d_c - mean)(...)^T).
    The plain sandwich A^-1 (sum g_c g_c^T) A^-1 runs low when a few clusters
    carry much of A (at 64x48 there are 48 clusters, and a tilted plane's near
    end holds most of the blur): the jackknife weighs each cluster's
    contribution by what the others leave, and tends to the sandwich as the
    clusters grow many.
    """
    return _covariance_of_pair(*_pair_arrays(jacs, imgs, target, weight, gain=gain), step=step, jackknife=jackknife)


def _pair_halves(Ja, Jb, ra, rb):
    """The paired estimate's pieces: symmetrised J_a^T J_b (2 x 2), and per pixel (H, W, 2) J_b^T r_a and J_a^T r_b."""
    gram = np.einsum("hwck,hwcl->kl", Ja, Jb)
    return 0.5 * (gram + gram.T), np.einsum("hwck,hwc->hwk", Jb, ra), np.einsum("hwck,hwc->hwk", Ja, rb)


def _covariance_of_pair(Ja, Jb, ra, rb, step=None, jackknife=True):
    """:func:`covariance_pair` from the arrays of :func:`_pair_arrays`."""
    gram, ba, ab = _pair_halves(Ja, Jb, ra, rb)
    g = _cluster_sums(ba + ab)
    Ac = _cluster_sums(_pixel_outer(Ja, Jb))
    Ac = Ac + np.swapaxes(Ac, 1, 2)
    if step is not None:
        g = g + Ac @ np.asarray(step, dtype=np.float64)
    cov = _sandwich(2.0 * gram, g.T @ g)
    if not jackknife or not np.all(np.isfinite(cov)) or len(g) < 8:
        return cov, gram
    rest = Ac.sum(axis=0)[None] - Ac
    with np.errstate(all="ignore"):
        if np.any(np.linalg.cond(rest) > 1e14):
            return cov, gram
        d = np.linalg.solve(rest, g[..., None])[..., 0]
    d = d - d.mean(axis=0)
    return (len(d) - 1) / len(d) * (d.T @ d), gram


def _noise_covariance(Ja, Jb, ra, rb):
    """The Monte Carlo part of the paired estimate's covariance (for stopping tests), from :func:`_pair_arrays`.

    Per pixel cluster, h_c = sum (J_b^T r_a - J_a^T r_b): the systematic term J̄^T r̄,
    common to both halves of the estimating function, cancels in the difference, while
    its noise (the renders', and the Jacobians' times the residual) has about the
    variance of the sum's. Returns A^-1 (sum_c h_c h_c^T) A^-1, A = J_a^T J_b + J_b^T J_a.
    Far from the root the sandwich's cluster terms g_c carry the misfit, whose spread
    over clusters made a long Newton step look shorter than half a standard error: a
    path-traced scene's refinement stopped after one evaluation, 65% off on the angle.
    """
    gram, ba, ab = _pair_halves(Ja, Jb, ra, rb)
    h = _cluster_sums(ba - ab)
    return _sandwich(2.0 * gram, h.T @ h)


def _sandwich(A, B):
    with np.errstate(all="ignore"):
        try:
            Ai = np.linalg.inv(A)
            if not np.all(np.isfinite(Ai)) or np.linalg.cond(A) > 1e14:
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            return np.full((2, 2), np.inf)
    return Ai @ B @ Ai


def _max_blur_px(scene, lens, depths) -> float:
    from .render import film_size, sensor_of
    f, a = lens
    s = sensor_of(scene)
    h, w = film_size(scene)
    pix = 2 * math.tan(math.radians(float(np.asarray(s.x_fov).ravel()[0])) / 2) / w
    t = math.tan(math.radians(a) / 2)
    return float(np.max(t * np.abs(1 - f / depths)) / pix) if len(depths) else 0.0


@dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit` that trade cost, precision and robustness; pass one to change them.

    ``precision``: the relative standard error wanted on both parameters; the
    final stage raises its spp (fresh seeds, from where it ended) until both
    stderrs are within it, up to ``max_spp_factor`` times the fit's spp. It
    stops early, with a warning, where the target's own noise alone exceeds
    the goal (more renders cannot help). 0 or None: one final stage.
    ``search``: the global stage (:class:`thinlens.search.SearchConfig`).
    ``refine_step``: the spp/4 refinement ends at its first Newton step under
    this many Monte Carlo standard errors (the point it reaches is taken).
    ``one_step``: the same for the final stage, whose last point is the
    result (the one-step estimator). ``corner_z``: the estimate must beat the
    no-blur image by this many standard errors of their loss difference for
    the status ``converged``. ``jackknife``: the cluster jackknife for the
    covariance (False: the plain cluster sandwich).
    """

    precision: float | None = 0.005
    max_spp_factor: int = 16
    search: object = None
    refine_step: float = 4.0
    refine_frac: float = 0.5
    one_step: float = 8.0
    corner_z: float = 3.0
    jackknife: bool = True

    def __post_init__(self):
        from .search import SearchConfig
        if self.search is None:
            object.__setattr__(self, "search", SearchConfig())
        if self.precision is not None and not (0 <= self.precision < 1):
            raise ValueError(f"precision must be in [0, 1) (a relative stderr), got {self.precision!r}")
        if int(self.max_spp_factor) < 1:
            raise ValueError(f"max_spp_factor must be >= 1, got {self.max_spp_factor!r}")


STATUSES = ("converged", "undetermined", "failed")


def fit(scene, target, *, init=None, spp=None, precision=None, max_spp=None, solver="levenberg-marquardt", mask=None,
        seed=0, progress=True, exposure="fit", target_filter=None, edges=True, unbiased=True, max_steps=40,
        rtol=1e-4, atol=1e-7, config: FitConfig | None = None) -> FitResult:
    """Recover (focus_dist, defocus_angle) of the scene's camera from ``target``.

    ``scene``: a scene from :func:`thinlens.load_scene` (geometry, materials,
    lights, pose and fov known); ``target``: linear (H, W, C) image of the
    film's size; ``init``: (focus_dist, defocus_angle) or None for the global
    search (:mod:`thinlens.search`); ``spp``: samples per pixel of each of the
    final stage's two renders (default: the scene's sampler, at least 64);
    ``precision``: the relative stderr wanted on both parameters (default
    ``config.precision``, 0.5%): the final stage raises its spp up to
    ``max_spp`` (default ``config.max_spp_factor`` x spp) to reach it, and says
    so where it cannot; ``solver``: one of :data:`SOLVERS` -- the
    least-squares solvers run the unbiased Newton refinement (with
    Levenberg-Marquardt as its fallback), BFGS and Nelder-Mead minimise the
    noise-corrected loss; ``mask``: optional (H, W) boolean of pixels to use;
    ``seed``: base Monte Carlo seed (runs are deterministic given it);
    ``exposure``: "fit" (default: one gain per colour channel between render
    and target, profiled out) or "fixed"; ``target_filter``: the target's
    pixel filter where known (a :mod:`thinlens.filters` spec, e.g.
    "blackman-harris:1.5", Blender Cycles' default), rendered by the fit;
    ``edges``: passed to the Jacobian;
    ``unbiased=False``: plain L2 everywhere, for comparison only; ``config``:
    a :class:`FitConfig`.

    The result's ``status``: ``converged``; ``undetermined`` (the image does
    not determine a parameter: a near-pinhole image, where angle ~ 0 is the
    answer and focus_dist is free, or a single depth); ``failed``. Raises
    ValueError on bad input before any rendering, and
    :class:`thinlens.render.RenderError` (one line naming the call and lens)
    when the renderer fails.
    """
    from .render import get_lens, sensor_of
    config = config or FitConfig()
    if target_filter is not None:
        from .filters import with_target_filter
        scene = with_target_filter(scene, target_filter)
    if precision is not None:
        config = dataclasses.replace(config, precision=precision)
    p = _Problem.make(scene, target, init=init, spp=spp, max_spp=max_spp, solver=solver, mask=mask, exposure=exposure,
                      config=config)
    f0, a0 = get_lens(p.scene)
    run = _Run(progress, jackknife=config.jackknife)
    from tqdm import tqdm
    run.bar = tqdm(desc="fit", unit="it", disable=not progress, leave=False)
    try:
        integrator, integrator_note = choose_integrator(p.scene)
        depths = scene_depths(p.scene)
        if len(depths) < 16:
            raise ValueError("scene: the camera sees (almost) no geometry: nothing carries blur")
        z_lo, z_hi = float(np.percentile(depths, 2)), float(np.percentile(depths, 98))
        coords = Coords(z_ref=math.sqrt(z_lo * z_hi))
        full = Level(p.scene, p.target, p.weight, 1, p.fit_gain)
        starts = _starts(p, full, coords, (z_lo, z_hi), integrator, seed, run)
        stages = _Stages(run=run, coords=coords, integrator=integrator, edges=edges, seed=seed, solver=solver,
                         unbiased=unbiased, max_steps=max_steps, rtol=rtol, atol=atol, config=config,
                         scale=_scale(full, starts[0], coords, max(2, p.spp // 16), seed, run, integrator, edges))
        z = _refine_starts(full, starts, stages, p, seed, run, coords, integrator)
        z, ok, msg, spp_used = _final(full, z, stages, p, run)
        lens = coords.to_lens_np(z)
        if not all(math.isfinite(x) for x in lens):
            raise FloatingPointError("fit: the solver produced a non-finite estimate")
        unc = _uncertainty(full, lens, stages, ok, p, spp_used, seed, run, integrator, edges)
        se = unc["se"]
        _identifiability(p.scene, lens, se, unc["cov"], unc["gram"], depths, p.warnings)
        if not unc["paired"]:
            p.warnings.append("uncertainty: from fresh Jacobians at the estimate (the final stage did not converge)")
        corner = _corner_gap(full, lens, p, spp_used, seed, run, integrator) if ok else math.nan
        status = _status(ok, lens, se, _max_blur_px(p.scene, lens, depths), corner, config, p.warnings)
        precision_met = _precision_met(lens, se, config.precision)
        if status == "converged" and not precision_met and config.precision:
            p.warnings.append(f"precision: stderrs {100 * se[0] / lens[0]:.2g}% and {100 * se[1] / lens[1]:.2g}% "
                              f"miss the goal of {100 * config.precision:.2g}% at {spp_used} spp (max_spp "
                              f"{p.max_spp}); raise max_spp or lower the goal")
    except Exception as e:
        from . import bridge
        err = bridge.take_error()
        if err is not None:
            raise err from e
        raise
    finally:
        run.bar.close()
        from .render import set_lens
        set_lens(p.scene, focus_dist=f0, defocus_angle=a0)
    return FitResult(focus_dist=lens[0], defocus_angle=lens[1], focus_dist_stderr=float(se[0]),
                     defocus_angle_stderr=float(se[1]), status=status, message=f"{msg}; rendered with {integrator_note}",
                     warnings=p.warnings, covariance=np.asarray(unc["cov"], dtype=float).tolist(),
                     gains=None if unc["gain"] is None or not p.fit_gain else [float(g) for g in unc["gain"]],
                     blur_z=unc["blur_z"], corner_z=None if math.isnan(corner) else float(corner),
                     precision=config.precision, precision_met=precision_met, spp=int(spp_used),
                     stages=_stage_stats(run), history=run.history, renders=run.renders,
                     wall_time_s=time.perf_counter() - run.t0)


@dataclass
class _Problem:
    """What fit() was given, checked: the scene (RGB film), target and weight, spp, budget, warnings."""

    scene: object
    target: np.ndarray
    weight: np.ndarray
    init: tuple | None
    spp: int
    max_spp: int
    fit_gain: bool
    config: FitConfig
    warnings: list

    @classmethod
    def make(cls, scene, target, *, init, spp, max_spp, solver, mask, exposure, config):
        from .render import sensor_of
        if solver not in SOLVERS:
            raise ValueError(f"solver: unknown value {solver!r}; expected one of {', '.join(SOLVERS)}")
        if exposure not in EXPOSURES:
            raise ValueError(f"exposure: unknown value {exposure!r}; expected one of {', '.join(EXPOSURES)}")
        sensor_of(scene)
        warnings: list[str] = []
        init = _check_init(init)
        scene, target = _rgb_scene(scene, target)
        target, weight = _check_target(scene, target, mask, warnings)
        if spp is None:
            spp = max(64, int(sensor_of(scene).sampler().sample_count()))
        if int(spp) != spp or int(spp) < 2:
            raise ValueError(f"spp must be an integer >= 2 (the corrected loss uses two renders), got {spp!r}")
        spp = int(spp)
        top = spp * int(config.max_spp_factor) if max_spp is None else max_spp
        if int(top) != top or int(top) < spp:
            raise ValueError(f"max_spp must be an integer >= spp ({spp}), got {max_spp!r}")
        return cls(scene, target, weight, init, spp, int(top), exposure == "fit", config, warnings)


def _starts(p: _Problem, full: Level, coords, depth_range, integrator, seed, run) -> list:
    """Where the refinement starts: ``init``, or the global search's starts (best first)."""
    if p.init is not None:
        return [coords.to_internal(*p.init)]
    from .render import film_size, sensor_of
    from .search import global_search
    x_fov = float(np.asarray(sensor_of(p.scene).x_fov).ravel()[0])
    pixel_tan = 2 * math.tan(math.radians(x_fov) / 2) / film_size(p.scene)[1]
    found = global_search(p.scene, p.target, p.weight, coords, depth_range, pixel_tan, integrator=integrator,
                          fit_gain=p.fit_gain, seed=seed, run=run, config=p.config.search)
    return found.starts


def _refine_starts(full, starts, stages, p: _Problem, seed, run, coords, integrator):
    """The starts at full resolution and spp/4 with common seeds; the best by the corrected loss (its runner-up
    named in a warning when within noise)."""
    spp_b = max(8, p.spp // 4)  # two renders of spp_b/2 >= 4 each: fewer make Newton's matrix too noisy
    cfg = p.config
    zs, floor, scored = [], None, []
    for ci, z in enumerate(starts):
        zr, ok_b, _ = stages.refine(full, z, spp_b, 20, f"refine{ci}", frac=cfg.refine_frac,
                                    one_step=cfg.refine_step, floor=floor, ends=zs)
        if zr is None:
            continue
        zs.append(zr)
        pl = run.pair_loss(full)
        scored.append(run.pair_terms(full) if ok_b else None)
        if pl is not None and (floor is None or pl[0] < floor[0]):
            floor = pl
    if not zs:
        return starts[0]
    if len(zs) == 1:
        return zs[0]
    # The refinements' last evaluations share their seeds: common-random-number losses already paid
    # for. Where they do not separate the candidates by AMBIGUOUS standard errors, two fresh renders
    # at each end at twice the spp decide (_rank).
    gap = -math.inf
    if all(t is not None for t in scored):
        ranked = sorted(((float(t.sum()) / full.n_used, zr, t) for zr, t in zip(zs, scored)), key=lambda r: r[0])
        gap = _rank_gap(ranked, full)
    if gap < AMBIGUOUS:
        ranked = _rank(full, zs, spp_b * 2, seed, 30, coords, integrator, run)
        gap = _rank_gap(ranked, full)
    a0_, a1_ = coords.to_lens_np(ranked[0][1]), coords.to_lens_np(ranked[1][1])
    rel = abs(a0_[0] - a1_[0]) / a0_[0] + abs(a0_[1] - a1_[1]) / a0_[1]
    if gap < AMBIGUOUS and rel > 0.02:
        p.warnings.append(f"ambiguous: a second solution focus_dist={a1_[0]:.4g}, defocus_angle={a1_[1]:.4g} "
                          f"fits within noise ({gap:.1f} standard errors worse); "
                          f"the twin on the other side of a depth is not ruled out by this image")
    return ranked[0][1]


def _final(full, z, stages, p: _Problem, run):
    """The final stage at the fit's spp (fresh seeds), then at more spp while the precision goal is not met.

    Each round's stderrs split into the target's part, which more renders do
    not shrink, and the renders' Monte Carlo part (:func:`_noise_covariance`),
    which falls as 1/spp: the next spp is the power-of-two multiple predicted
    to meet the goal, within ``max_spp``. Returns (z, ok, message, spp).
    """
    cfg, spp = p.config, p.spp
    for rnd in range(4):
        stage = "final" if rnd == 0 else f"final{rnd}"
        z, ok, msg = stages.refine(full, z, spp, 40 + 2 * rnd, stage, frac=0.25, each=spp, one_step=cfg.one_step)
        if not ok or not cfg.precision or not stages.paired:
            return z, ok, msg, spp
        lens = np.array(stages.coords.to_lens_np(z))
        total = run.pair_covariance(full, at=lens)
        noise = run.noise_covariance(full)
        if total is None or noise is None:
            return z, ok, msg, spp
        var, mc = np.diag(total[0]), np.clip(np.diag(noise), 0, None)
        goal = (0.9 * cfg.precision * lens) ** 2
        short = var > (cfg.precision * lens) ** 2
        if not np.any(short) or not np.all(np.isfinite(var)):
            return z, ok, msg, spp
        own = np.clip(var - mc, 0, None)  # the target's noise (and any misfit): not the renders'
        if np.all(mc[short] < 0.25 * var[short]):
            i = int(np.argmax(np.where(short, var / goal, 0)))
            p.warnings.append(f"precision: the target's own noise limits {PARAMS[i]} to a stderr of about "
                              f"{100 * math.sqrt(own[i]) / abs(lens[i]):.2g}%: more samples cannot reach "
                              f"{100 * cfg.precision:.2g}%")
            return z, ok, msg, spp
        with np.errstate(divide="ignore"):
            need = float(np.max(np.where(goal > own, mc * spp / np.maximum(goal - own, 1e-300), np.inf)))
        nxt = min(p.max_spp, spp * 2 ** max(1, math.ceil(math.log2(min(max(need / spp, 1.0), 2.0 ** 20)))))
        if nxt <= spp:
            return z, ok, msg, spp
        spp = nxt
    return z, ok, msg, spp


def _uncertainty(full, lens, stages, ok, p: _Problem, spp, seed, run, integrator, edges) -> dict:
    """Covariance of the estimate (the final pair's cluster jackknife; fresh Jacobians after a failed stage),
    its stderrs, J^T J, the exposure gain and the blur score."""
    cov, gram = (run.pair_covariance(full, at=lens) if stages.paired and ok else None) or (None, None)
    paired = cov is not None
    gain = full.gain(run.last[2]) if paired else None
    if cov is None:
        from .render import jacobian, render
        kw = dict(focus_dist=lens[0], defocus_angle=lens[1], spp=spp, integrator=integrator)
        if edges is not True:
            kw["edges"] = edges
        _, jac = jacobian(p.scene, seed=_seeds(seed, 50), **kw)
        _, jac2 = jacobian(p.scene, seed=_seeds(seed, 52), **kw)
        img = render(p.scene, seed=_seeds(seed, 51), focus_dist=lens[0], defocus_angle=lens[1], spp=spp,
                     integrator=integrator)
        run.renders += 3
        gain = full.gain(img)
        jac, jac2 = (j.astype(np.float64) * gain[:, None] for j in (jac, jac2))
        cov = covariance(jac, full.residual(img), p.weight, jac2)
        gram = np.einsum("hwck,hwcl->kl", jac * p.weight[..., None], jac2 * p.weight[..., None])
        gram = 0.5 * (gram + gram.T)
    se = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.array([np.inf, np.inf])
    blur_z = _blur_warning(run, full, gain, p.warnings) if paired else None  # needs the final pair
    return dict(cov=cov, gram=gram, se=se, gain=gain, paired=paired, blur_z=blur_z)


def _corner_gap(full, lens, p: _Problem, spp, seed, run, integrator) -> float:
    """How many standard errors the no-blur image's corrected loss lies above the estimate's.

    The no-blur corner is a stationary point of every loss (the image's
    derivative in the angle vanishes there), where a solver "converges"
    whatever the data say: the estimate counts only if the data prefer it. The
    estimate's loss is the final pair's; the pinhole's, two renders at spp/4
    with fresh seeds (independent of the final pair: their variances add).
    """
    from .render import render
    est = run.pair_loss(full)
    if est is None:
        return math.nan
    spp = max(2, spp // 4)
    pair = np.stack([render(p.scene, focus_dist=lens[0], defocus_angle=0.0, spp=spp, seed=_seeds(seed, 60 + i),
                            integrator=integrator) for i in (0, 1)])
    run.renders += 2
    ra, rb = full.residual(pair)
    run.stage, run.iteration = "corner", 0
    loss = float(np.sum(ra * rb)) / full.n_used
    d2 = (ra - rb) ** 2
    var = float(np.sum(0.25 * (ra + rb) ** 2 * d2 + 0.25 * d2 ** 2)) / full.n_used ** 2
    run.log("corrected", (lens[0], 0.0), loss)
    sd = math.sqrt(var + est[1])
    return (loss - est[0]) / sd if sd > 0 else math.inf


def _status(ok, lens, se, blur_px, corner, config: FitConfig, warnings) -> str:
    """converged / undetermined / failed (see :func:`fit`), with a warning saying why where not converged."""
    if not ok:
        return "failed"
    if blur_px < 0.5:
        return "undetermined"  # _identifiability has said so: a near-pinhole image
    if not (corner > config.corner_z):
        warnings.append(f"undetermined: the data do not prefer this blur to none (the no-blur image's loss is "
                        f"{corner:.1f} standard errors above the estimate's, under {config.corner_z:g})")
        return "undetermined"
    if not all(math.isfinite(e) and e < abs(v) for e, v in zip(se, lens)):
        return "undetermined"  # _identifiability names the parameter
    return "converged"


def _precision_met(lens, se, precision) -> bool:
    return bool(precision) and all(math.isfinite(e) and e <= precision * abs(v) for e, v in zip(se, lens))


def _stage_stats(run) -> list:
    """Per stage: evaluations, renderer calls and seconds, from the history (stages in order of first use)."""
    out, prev_r, prev_t = {}, 0, 0.0
    for e in run.history:
        name = e["stage"].rstrip("0123456789") or e["stage"]
        s = out.setdefault(name, dict(stage=name, evaluations=0, renders=0, seconds=0.0))
        s["evaluations"] += 1
        s["renders"] += e["renders"] - prev_r
        s["seconds"] += e["wall_time"] - prev_t
        prev_r, prev_t = e["renders"], e["wall_time"]
    return list(out.values())


def _scale(level, z, coords, spp, seed, run, integrator, edges):
    """The residual's Gauss-Newton scale c = |J_z|_F / sqrt(2) (normalised per pixel) at ``z``.

    Residuals are divided by c (and losses by c^2) so that solver damping and
    tolerances are scale-free; one Jacobian at the coarse level, shared by all stages.
    """
    from .render import jacobian
    f, a = coords.to_lens_np(z)
    kw = {} if edges is True else {"edges": edges}
    _, jac = jacobian(level.scene, focus_dist=f, defocus_angle=a, spp=spp, seed=_seeds(seed, 1),
                      integrator=integrator, **kw)
    run.renders += 1
    Jz = np.einsum("hwck,kl->hwcl", jac.astype(np.float64) * level.weight[..., None], coords.dlens_dz(z))
    c = math.sqrt(float(np.sum(Jz * Jz)) / level.n_used / 2.0)
    return c if c > 0 and math.isfinite(c) else 1.0


@dataclass
class _Stages:
    """The solver runs of one fit: a local solve, and the unbiased refinement at full resolution."""

    run: _Run
    coords: Coords
    integrator: object
    edges: object
    seed: int
    solver: str
    unbiased: bool
    max_steps: int
    rtol: float
    atol: float
    scale: float
    config: FitConfig = None

    #: Longest Newton step (internal units: relative inverse focus, log tan(angle/2)).
    MAX_MOVE = 0.5

    @property
    def least_squares(self) -> bool:
        return self.solver in ("levenberg-marquardt", "gauss-newton")

    @property
    def paired(self) -> bool:
        """Refinement by Gauss-Newton on the paired residual (least-squares solvers, noise correction on)."""
        return self.least_squares and self.unbiased

    def _args(self, level, ctl, k):
        import jax.numpy as jnp
        return (jnp.asarray(ctl), jnp.asarray(self.coords.z_ref), jnp.asarray(level.target),
                jnp.asarray(level.weight), jnp.asarray(k), jnp.asarray(level.fit_gain))

    def _renderer(self, level):
        from .bridge import Renderer
        return Renderer(level.scene, integrator=self.integrator, edges=self.edges, counter=self.run.counter(level))

    def local(self, level, z, spp, k, name, *, rtol=None, settled=None, solver=None, max_steps=None):
        """The chosen solver on a deterministic objective (common random numbers within the stage).

        Least squares: one render and its exact derivative. Scalar minimisers:
        the corrected loss of two half-spp renders (or the plain loss with
        ``unbiased=False``).
        """
        solver = solver or self.solver
        seeds = (_seeds(self.seed, 2 * k), _seeds(self.seed, 2 * k + 1))
        r = self._renderer(level)
        n = level.n_used
        if solver in ("levenberg-marquardt", "gauss-newton"):
            fn, args = _residual_single, self._args(level, r.ctl(seeds[0], seeds[0], spp), 1 / math.sqrt(n) / self.scale)
        else:
            c2 = 1.0 if solver == "nelder-mead" else self.scale ** 2
            if self.unbiased:
                fn, args = _loss_corrected, self._args(level, r.ctl(seeds[0], seeds[1], max(1, spp // 2)), 1 / n / c2)
            else:
                fn, args = _loss_plain, self._args(level, r.ctl(seeds[0], seeds[0], spp), 1 / n / c2)
        settled = settled or _moved_less_than(1e-4)
        return _solve(solver, fn, z, args, max_steps=max_steps or self.max_steps, rtol=rtol or self.rtol, atol=self.atol,
                      run=self.run, stage=name, coords=self.coords, settled=settled)

    def refine(self, level, z, spp, k, name, *, frac, each=None, one_step=0.0, floor=None, ends=()):
        """Unbiased refinement at ``spp``, ending when a step moves less than ``frac`` standard errors.

        Least-squares solvers: Newton's method (optimistix.Newton) on the
        estimating equation of :func:`_estimating` (two independent renders of
        ``each`` spp, default spp/2, each residual with the other's Jacobian:
        unbiased root),
        falling back to Levenberg-Marquardt if it runs off. Scalar minimisers,
        and ``unbiased=False``: :meth:`local`.
        """
        if not self.paired:
            return self.local(level, z, spp, k, name)
        seeds = (_seeds(self.seed, 2 * k), _seeds(self.seed, 2 * k + 1))
        r = self._renderer(level)
        args = self._args(level, r.ctl(seeds[0], seeds[1], each or max(1, spp // 2)), 1 / (level.n_used * self.scale ** 2))
        def newton(z0, stage, floor=None, ends=()):
            settled = _within_noise(self.run, level, self.coords, frac, one_step=one_step, floor=floor, ends=ends)
            zr, ok, msg = _solve("newton", _estimating(), z0, args, max_steps=min(self.max_steps, 12), rtol=self.rtol,
                                 atol=self.atol, run=self.run, stage=stage, coords=self.coords,
                                 max_move=self.MAX_MOVE, settled=settled)
            if settled.dropped:
                return None, False, f"{stage}: dropped ({settled.dropped})"
            if ok and settled.mean is not None:
                return settled.mean, ok, f"{msg} (circling within the noise: the mean of its last iterates)"
            return zr, ok, msg
        zr, ok, msg = newton(z, name, floor, ends)
        if ok or zr is None:
            return zr, ok, msg
        # Newton ran off: Levenberg-Marquardt (damped, but on the biased plain loss) finds the
        # basin again, and Newton from there the unbiased root.
        z2, _, msg2 = self.local(level, z, spp, k + 1, f"{name}-damped", solver="levenberg-marquardt")
        z3, ok3, msg3 = newton(z2, f"{name}-again")
        return (z3, ok3, f"{msg}; {msg2}; {msg3}") if ok3 else (z2, False, f"{msg}; {msg2}; {msg3}")


#: A warning when the score test of a lens-independent blur (:func:`blur_misfit`) is beyond
#: BLUR_Z standard errors. Under a correct model it is centred, but wider than a standard normal:
#: sd 1.36 and |z| up to 4.3 over 24 fits of the examples (``scripts/target_mismatch.py``).
BLUR_Z = 5.0


def _laplacian(img: np.ndarray) -> np.ndarray:
    """5-point Laplacian of (H, W, C) per channel, edges replicated."""
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    return p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * img


def blur_misfit(Ja, Jb, ra, rb, Ia, Ib, weight):
    """Score test for a blur the lens does not explain (another pixel filter, a soft photo): (z, sigma2_px).

    The arrays of a pair evaluation (:func:`_pair_arrays`: masked, exposure
    applied; ``Ia``, ``Ib`` the renders with the exposure applied). A Gaussian
    blur of variance s (pixels^2) added to the render changes it by
    ``D = Laplacian(I) / 2`` per unit of s (the heat equation). The score is
    the pair's ``sum r_a D_b + r_b D_a`` (each residual meets the other
    render's Laplacian: no noise correlation), with D first regressed on the
    lens Jacobians (the lens is refitted to first order, and the residual's
    systematic part at an evaluated lens off the estimate cancels); its
    standard error from the 8x8-pixel cluster sums. Returns the z-score and
    the one-step estimate of s: negative z, positive s: the target is blurrier
    than the renders by a blur the same at every depth; positive z: sharper.
    """
    Da, Db = 0.5 * _laplacian(Ia) * weight, 0.5 * _laplacian(Ib) * weight
    ja, jb = Ja.reshape(-1, 2), Jb.reshape(-1, 2)  # matrix products: BLAS, not einsum's generic loop
    A = ja.T @ jb
    A = A + A.T
    b = ja.T @ Db.ravel() + jb.T @ Da.ravel()
    with np.errstate(all="ignore"):
        beta = np.linalg.lstsq(A, b, rcond=1e-10)[0]
    Da = Da - Ja @ beta
    Db = Db - Jb @ beta
    terms = _cluster_sums((ra * Db + rb * Da).sum(axis=-1))
    score, var = float(terms.sum()), float(np.sum(terms ** 2))
    info = 2.0 * float(np.vdot(Da, Db))
    z = score / math.sqrt(var) if var > 0 else 0.0
    return z, (-score / info if info > 0 else math.nan)


def _blur_warning(run, level, gain, warnings):
    """:func:`blur_misfit` of the last pair evaluation, with a warning beyond BLUR_Z. Returns z."""
    imgs = np.asarray(run.last[2], dtype=np.float64) * gain
    z, s2 = blur_misfit(*run._pair(level), imgs[0], imgs[1], level.weight)
    if abs(z) <= BLUR_Z:
        return z
    size = f"; about a Gaussian of {math.sqrt(s2):.2g} px" if z < 0 and s2 > 0 else ""
    which = (f"blurrier than renders of the scene by a blur that is the same at every depth{size}: another "
             "renderer's pixel filter, or a soft photo?" if z < 0 else
             "sharper than renders of the scene where defocus cannot explain it: is the scene's pixel filter wider "
             "than the target's?")
    warnings.append(f"blur: the target is {which} (score test {abs(z):.0f} standard errors); focus_dist and "
                    "defocus_angle take it for defocus and are biased: give the scene's film the target's rfilter")
    return z


def _identifiability(scene, lens, se, cov, gram, depths, warnings):
    """Warnings for what the image does not determine; ``gram`` = J^T J (two independent Jacobians)."""
    f, a = lens
    blur = _max_blur_px(scene, lens, depths)
    if blur < 0.5:
        warnings.append(f"focus_dist: not identifiable: the estimated blur is at most {blur:.2g} px over the "
                        "visible depths (a near-pinhole image); defocus_angle is only bounded above")
    names = (("focus_dist", f, se[0]), ("defocus_angle", a, se[1]))
    weak = [n for n, v, e in names if not (e < 0.1 * abs(v))]
    for n, v, e in names:
        if n in weak:
            warnings.append(f"{n}: poorly determined by this image (stderr {e:.3g} is "
                            f"{'inf' if not math.isfinite(e) else f'{100 * e / abs(v):.0f}%'} of the estimate)")
    if not weak:
        return
    # How parallel the two derivative images are: |cos| near 1 means the image only fixes one combination
    # (from the covariance when it is finite, else from J^T J itself).
    if np.all(np.isfinite(cov)) and se[0] > 0 and se[1] > 0:
        corr = -cov[0, 1] / (se[0] * se[1])
    else:
        d = math.sqrt(abs(gram[0, 0] * gram[1, 1]))
        corr = gram[0, 1] / d if d > 0 and math.isfinite(d) else 1.0
    if abs(corr) > 0.98 or not np.all(np.isfinite(cov)):
        warnings.append(f"focus_dist and defocus_angle: derivative images {abs(corr):.3f} parallel: only the "
                        "combination tan(defocus_angle/2)*|1 - focus_dist/z| (the blur at the visible depths) "
                        "is determined")
