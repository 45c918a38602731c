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
4. **Blind start** (no ``init``). A grid over the scene's depth range (from
   pinhole rays) and over tan(angle/2) from 0.15 pixel to 0.9 (84 degrees),
   at reduced resolution and spp, scored by plain L2 with common random
   numbers. The resolution is the finest at which the grid's renders draw
   at most the samples of one final render (GRID_BUDGET; at most 64 pixels
   wide where that is finer): a faint blur needs the pixels, and the user's
   spp says what the scene's noise needs. The grid's images are rendered in
   one launch (:func:`thinlens.render.render_lenses`), with the common random
   numbers of one seed. Up to three starts go on: the best
   points of focus rows apart (the twin solution on the other side of the
   nearer depth is among them).
5. **Coarse refinement**: each candidate by the chosen solver at the coarse
   level (a few cheap iterations: only the basin matters there); candidates
   that end near each other with no loss barrier between are merged.
6. **Unbiased refinement** at full resolution: Newton's method
   (``optimistix.Newton``) on the estimating equation of two independent
   renders (below), first at spp/4 for every surviving candidate (one whose
   Newton model cannot reach the best loss so far is dropped at its first
   evaluation; of the rest the better by the noise-corrected loss is kept,
   with a warning when the runner-up is within noise: the stages' last
   evaluations, at seeds they share, decide when they are clear, fresh
   renders otherwise), then at the final spp with fresh seeds. The
   first ends at its first step that moves both parameters by less than
   REFINE_STEP of their Monte Carlo standard errors (:func:`_noise_covariance`:
   far from the root the sandwich's also carry the misfit), taking the point
   that step reaches: the statistical precision, not a float tolerance,
   decides when to stop. The final stage starts within a few standard errors
   of its root and ends at its first Newton step shorter than ONE_STEP
   standard errors: the point that step reaches is the result (the one-step
   estimator), not evaluated again.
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

    ``history`` holds one entry per renderer evaluation: ``stage`` (blind,
    coarse*, refine*, final, polish), ``iteration`` (the solver's iteration in
    that stage, or the blind grid point), ``kind`` (render, jacobian, or
    corrected for a noise-corrected grid loss), ``params`` [focus_dist,
    defocus_angle], ``loss`` (mean squared masked residual there),
    ``renders`` (renderer calls so far: a primal render or a Jacobian counts
    one each), ``wall_time`` (seconds since the start) and, for an evaluation
    made by a solver step, ``estimate`` [focus_dist, defocus_angle]: the
    solver's estimate after that step (where it would stop now: the point a
    trust-region step kept, Nelder-Mead's best vertex), which need not be
    the point evaluated.
    """

    focus_dist: float
    defocus_angle: float
    focus_dist_stderr: float
    defocus_angle_stderr: float
    converged: bool
    message: str
    warnings: list = field(default_factory=list)
    history: list = field(default_factory=list)
    renders: int = 0
    wall_time_s: float = 0.0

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
            json.dump(self.to_dict(), fh, indent=1)
        os.replace(tmp, path)

    def summary(self) -> str:
        lines = [f"focus_dist    = {self.focus_dist:.6g} ± {self.focus_dist_stderr:.3g}",
                 f"defocus_angle = {self.defocus_angle:.6g} ± {self.defocus_angle_stderr:.3g} deg",
                 f"converged: {self.converged} ({self.message})",
                 f"renders: {self.renders}, wall time: {self.wall_time_s:.1f} s"]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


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


def _downsample(img: np.ndarray, k: int) -> np.ndarray:
    h, w = img.shape[0] // k, img.shape[1] // k
    return img[: h * k, : w * k].reshape(h, k, w, k, -1).mean(axis=(1, 3))


def _level(scene, target, weight, k: int, spp: int, integrator, fit_gain: bool = True) -> Level:
    from .scenes import camera_dict, with_sensor
    if k == 1:
        return Level(scene, target, weight, 1, fit_gain)
    h, w = target.shape[0] // k, target.shape[1] // k
    small = with_sensor(scene, camera_dict(scene, film={"type": "hdrfilm", "width": w, "height": h,
                                                        "rfilter": {"type": "box"}},
                                           sampler={"type": "independent", "sample_count": spp}))
    wt = _downsample(weight, k)
    tg = np.where(wt > 0, _downsample(target * weight, k) / np.maximum(wt, 1e-12), 0.0)
    return Level(small, tg, (wt > 0.999).astype(np.float64), k, fit_gain)


#: The blind grid's sample budget: its renders together draw at most GRID_BUDGET times the
#: samples of one render at the final spp (plus the launches' fixed cost). A fixed sample
#: count spread over fewer, larger pixels has the same noise per coarse pixel, and finer
#: pixels keep a small blur visible: the finest level within the budget is the best one.
GRID_BUDGET = 1.0
#: The blind grid's size: focus rows, aperture columns (see _blind_search).
GRID_SHAPE = (12, 8)


def _coarse_factor(h: int, w: int, spp: int, blind_spp: int, budget: float = GRID_BUDGET, max_width: int = 64) -> int:
    """Downsampling factor k of the coarse level (a divisor of both sides; films of at least 16 x 8).

    The smallest k at which the film is at most ``max_width`` pixels wide (a launch
    that small costs its fixed overhead more than its samples) or at which the grid's
    n = GRID_SHAPE[0] * GRID_SHAPE[1] renders at ``blind_spp`` fit the budget,
    n * blind_spp / k^2 <= budget * spp; the largest valid k if neither holds. At
    256 x 192 and 64 spp: k = 4 (64 x 48) both ways. A high final spp -- a noisy
    integrator, a faint blur -- buys a finer grid: a path-traced floor at 160 x 120
    and 1024 spp whose blur is 1-2.5 px had its grid at 40 x 30 miss the truth's
    basin (docs/stability.md); at k = 1 the grid's best point lies beside the truth.
    """
    g = math.gcd(h, w)
    n = GRID_SHAPE[0] * GRID_SHAPE[1]
    best = 1
    for k in range(1, g + 1):
        if g % k == 0 and w // k >= 16 and h // k >= 8:
            best = k
            if w // k <= max_width or n * blind_spp <= budget * spp * k * k:
                break
    return best


# --------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------

class _Run:
    """Book-keeping shared by all stages: renderer calls, history, time, progress, the last evaluation."""

    def __init__(self, progress: bool):
        self.t0 = time.perf_counter()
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
        return _covariance_of_pair(*arrays, step=step)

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


#: Coarse-stage ends (internal units, and the loss): a step under 1% in inverse focus and in
#: tan(angle/2); an iterate within 5% of an earlier candidate's end; or a step that lowered the
#: coarse loss by less than 0.2%.
COARSE_XTOL, COARSE_NEAR, COARSE_FLAT = 1e-2, 5e-2, 2e-3
#: Most coarse steps for the best start and for each further one. Further starts that are still
#: walking after 6 steps are on a long slope (towards focus in front of everything, on the
#: spheres); they go on from where they are, and the full-resolution stage drops them at their
#: first evaluation when they cannot reach the best loss (_hopeless).
COARSE_STEPS = (12, 6)


def _coarse_settled(run: _Run, ends, xtol=COARSE_XTOL, near=COARSE_NEAR, flat=COARSE_FLAT):
    """A ``settled`` test for the coarse stage: it has found its basin.

    The coarse level only has to find basins: its own optimum lies a few
    percent from the full-resolution one (reduced resolution, few samples).
    Settled when a step moves less than ``xtol`` (internal units: relative
    inverse focus, log tan(angle/2)); when the iterate walks to within
    ``near`` of an earlier candidate's end (that basin; the barrier test of
    :func:`_merge_basins` then decides); or when the last step lowered the
    loss by less than the fraction ``flat``: the iterate is then walking along
    the valley of equal blur, where the coarse level cannot tell positions
    apart (its own Monte Carlo noise is ~sqrt(2 / pixels), over 1% of the
    loss at 64x48) and the truth and its twin can lie with no barrier between;
    the full-resolution stage chooses there. ``flat=None`` (Nelder-Mead, whose
    successive evaluations are not descent steps): no loss test.
    """
    start = len(run.history)

    def settled(y_prev, y):
        if _dist(y, y_prev) < xtol:
            return True
        if any(_dist(y, e) < near for e in ends):
            return True
        if flat is None:
            return False
        losses = [e["loss"] for e in run.history[start:]]
        return len(losses) >= 2 and losses[-2] - losses[-1] < flat * abs(losses[-2])
    return settled


#: The refinement at spp/4 ends at its first Newton step that moves both parameters by less than
#: REFINE_STEP of their standard errors there (about twice the final stage's), taking the point
#: that step reaches (the one-step estimator, as the final stage: see ONE_STEP), or when a step
#: moves them by less than REFINE_FRAC; the final stage takes it from there. Measured by
#: ``scripts/refine_step.py`` (6 blind fits per example): REFINE_STEP 4 against 0 (the REFINE_FRAC
#: test alone) saves one evaluation per candidate (box_wall 7.5 -> 6.0 per fit, spheres 6.2 -> 4.0,
#: tilted_plane 3.8 -> 2.8) with no more final evaluations and the same errors in standard errors;
#: 8 made the final stage need a second evaluation more often on the spheres.
REFINE_FRAC, REFINE_STEP = 0.5, 4.0

#: The final stage ends at its first Newton step that moves both parameters by less than
#: ONE_STEP standard errors; the point it reaches is the result (the one-step estimator, see
#: _within_noise). Measured by ``scripts/one_step.py`` (30 blind fits, three examples, five
#: lenses): the first step was under 8 in 27, the second in the other 3; the one-step and the
#: iterated results differ by 0.12 standard errors (median), at most 1.31, about what the
#: iterates themselves circle over on the spheres (edges make the fixed-seed render piecewise
#: constant).
ONE_STEP = 8.0


def _within_noise(run: _Run, level: Level, coords: Coords, frac: float, xtol=1e-5, window=4, band=1.0,
                  one_step=0.0, floor=None, ends=(), near=COARSE_NEAR):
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


#: The cluster jackknife in covariance_pair (False: the plain sandwich; ``scripts/coverage.py
#: --plain-sandwich`` compares the two).
JACKKNIFE = True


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
                    gain=None):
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
    return _covariance_of_pair(*_pair_arrays(jacs, imgs, target, weight, gain=gain), step=step)


def _pair_halves(Ja, Jb, ra, rb):
    """The paired estimate's pieces: symmetrised J_a^T J_b (2 x 2), and per pixel (H, W, 2) J_b^T r_a and J_a^T r_b."""
    gram = np.einsum("hwck,hwcl->kl", Ja, Jb)
    return 0.5 * (gram + gram.T), np.einsum("hwck,hwc->hwk", Jb, ra), np.einsum("hwck,hwc->hwk", Ja, rb)


def _covariance_of_pair(Ja, Jb, ra, rb, step=None):
    """:func:`covariance_pair` from the arrays of :func:`_pair_arrays`."""
    gram, ba, ab = _pair_halves(Ja, Jb, ra, rb)
    g = _cluster_sums(ba + ab)
    Ac = _cluster_sums(_pixel_outer(Ja, Jb))
    Ac = Ac + np.swapaxes(Ac, 1, 2)
    if step is not None:
        g = g + Ac @ np.asarray(step, dtype=np.float64)
    cov = _sandwich(2.0 * gram, g.T @ g)
    if not JACKKNIFE or not np.all(np.isfinite(cov)) or len(g) < 8:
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


def fit(scene, target, *, init=None, spp=None, solver="levenberg-marquardt", mask=None, seed=0, progress=True,
        exposure="fit", edges=True, unbiased=True, max_steps=40, rtol=1e-4, atol=1e-7, blind_spp=8) -> FitResult:
    """Recover (focus_dist, defocus_angle) of the scene's camera from ``target``.

    ``scene``: a scene from :func:`thinlens.load_scene` (geometry, materials,
    lights, pose and fov known); ``target``: linear (H, W, C) image of the
    film's size; ``init``: (focus_dist, defocus_angle) or None for the blind
    search; ``spp``: samples per pixel of each of the final stage's two renders
    (least squares; the scalar solvers split it between their two; default: the scene's
    sampler, at least 64); ``solver``: one of :data:`SOLVERS` -- the
    least-squares solvers (Levenberg-Marquardt, Gauss-Newton) run the coarse
    stage and are the fallback of the Newton refinement on the unbiased
    estimating equation; BFGS and Nelder-Mead run every stage on the
    noise-corrected loss; ``mask``: optional (H, W) boolean of pixels to use;
    ``seed``: base Monte Carlo seed (runs are deterministic given it);
    ``exposure``: "fit" (default) makes one gain per colour channel between
    the renders and the target a nuisance parameter, profiled out at every
    evaluation: a target from another renderer, or a photo, rarely shares
    Mitsuba's exposure, and a gain of 1.05 left in the residual moved the
    lens by 4% (it changes contrast, which the fit would take for blur);
    fitting it raises the lens standard errors by 0.02-1.9% on the examples
    (``scripts/target_mismatch.py``).
    "fixed": the renders' radiometry is the target's;
    ``edges``: passed to the Jacobian; ``unbiased=False`` turns the
    noise-bias corrections off (``solver`` on plain L2 with the exact
    derivative of the noisy render at every stage), for comparison only.
    Raises ValueError on bad input before any rendering.
    """
    from .render import get_lens, sensor_of
    if solver not in SOLVERS:
        raise ValueError(f"solver: unknown value {solver!r}; expected one of {', '.join(SOLVERS)}")
    if exposure not in EXPOSURES:
        raise ValueError(f"exposure: unknown value {exposure!r}; expected one of {', '.join(EXPOSURES)}")
    fit_gain = exposure == "fit"
    sensor_of(scene)
    warnings: list[str] = []
    init = _check_init(init)
    scene, target = _rgb_scene(scene, target)
    target, weight = _check_target(scene, target, mask, warnings)
    if spp is None:
        spp = max(64, int(sensor_of(scene).sampler().sample_count()))
    if int(spp) < 2:
        raise ValueError(f"spp must be >= 2 (the corrected loss uses two half-spp renders), got {spp!r}")
    spp = int(spp)
    f0, a0 = get_lens(scene)

    run = _Run(progress)
    from tqdm import tqdm
    run.bar = tqdm(desc="fit", unit="it", disable=not progress, leave=False)
    try:
        integrator, integrator_note = choose_integrator(scene)
        depths = scene_depths(scene)
        if len(depths) < 16:
            raise ValueError("scene: the camera sees (almost) no geometry: nothing carries blur")
        z_lo, z_hi = float(np.percentile(depths, 2)), float(np.percentile(depths, 98))
        coords = Coords(z_ref=math.sqrt(z_lo * z_hi))
        full = Level(scene, target, weight, 1, fit_gain)
        k = _coarse_factor(*target.shape[:2], spp, blind_spp)
        coarse = _level(scene, target, weight, k, blind_spp, integrator, fit_gain)

        if init is None:
            candidates = _blind_search(coarse, coords, (z_lo, z_hi), blind_spp, seed, run, integrator)
        else:
            candidates = [coords.to_internal(*init)]
        stages = _Stages(run=run, coords=coords, integrator=integrator, edges=edges, seed=seed, solver=solver,
                         unbiased=unbiased, max_steps=max_steps, rtol=rtol, atol=atol,
                         scale=_scale(coarse, candidates[0], coords, blind_spp * 2, seed, run, integrator, edges))

        # Stage A: each candidate refined at the coarse level (exact derivative of a common-random-
        # numbers objective: biased towards less blur at this spp, but only the basin matters
        # here). Candidates that end in one basin are merged; none is dropped for its loss: at
        # reduced resolution the occlusion edges that tell a twin from the truth are blurred away
        # (box_wall at (8, 2): the coarse level preferred the twin at 17, 0.55 by > 3 standard
        # errors; full resolution picks the truth).
        if coarse.factor > 1:
            zs = []
            for ci, z in enumerate(candidates):
                zs.append(stages.local(coarse, z, blind_spp * 2, 10 + ci, f"coarse{ci}", rtol=1e-3,
                                       max_steps=min(max_steps, COARSE_STEPS[min(ci, 1)]),
                                       settled=_coarse_settled(run, zs, flat=None if solver == "nelder-mead"
                                                               else COARSE_FLAT))[0])
            candidates = _merge_basins(coarse, zs, blind_spp * 2, seed, coords, integrator, run)
        # Stage B: the candidates at full resolution and spp/4, with common seeds; the better kept.
        spp_b = max(8, spp // 4)  # two renders of spp_b/2 >= 4 each: fewer make Newton's matrix too noisy
        zs, floor, scored = [], None, []
        for ci, z in enumerate(candidates):
            zr, ok_b, _ = stages.refine(full, z, spp_b, 20, f"refine{ci}", frac=REFINE_FRAC, one_step=REFINE_STEP,
                                        floor=floor, ends=zs)
            if zr is None:
                continue
            zs.append(zr)
            pl = run.pair_loss(full)
            scored.append(run.pair_terms(full) if ok_b else None)
            if pl is not None and (floor is None or pl[0] < floor[0]):
                floor = pl
        if len(zs) > 1:
            # Ranked first by the corrected loss of each stage's last evaluation: the stages share
            # their seeds, so these are common-random-number losses already paid for, each a step of
            # less than REFINE_STEP noise standard errors from its stage's end (k standard errors off
            # the root raise the loss by about k^2 / sqrt(pixels) of its own standard error: 0.04 at
            # k = 4 and 256x192x3 values). Where that does not
            # separate them by AMBIGUOUS standard errors (and where a stage did not converge, or for
            # the other solvers), two fresh renders at each end at twice the spp decide (_rank): at
            # the refinement's own spp a Gaussian-filtered box_wall target picked the worse of two
            # candidates, 0.4 standard errors apart, whose loss at 256 spp was twice the other's.
            gap = -math.inf
            if all(t is not None for t in scored):
                ranked = sorted(((float(t.sum()) / full.n_used, zr, t) for zr, t in zip(zs, scored)),
                                key=lambda r: r[0])
                gap = _rank_gap(ranked, full)
            if gap < AMBIGUOUS:
                ranked = _rank(full, zs, spp_b * 2, seed, 30, coords, integrator, run)
                gap = _rank_gap(ranked, full)
            z0_, z1_ = ranked[0][1], ranked[1][1]
            a0_, a1_ = coords.to_lens_np(z0_), coords.to_lens_np(z1_)
            rel = abs(a0_[0] - a1_[0]) / a0_[0] + abs(a0_[1] - a1_[1]) / a0_[1]
            if gap < AMBIGUOUS and rel > 0.02:
                warnings.append(f"ambiguous: a second solution focus_dist={a1_[0]:.4g}, defocus_angle={a1_[1]:.4g} "
                                f"fits within noise ({gap:.1f} standard errors worse); "
                                f"the twin on the other side of a depth is not ruled out by this image")
            zs = [ranked[0][1]]
        z = zs[0]

        # Stage C: the final spp with fresh seeds (for least squares: two renders of spp each), until
        # a step moves less than ONE_STEP standard errors (the one-step estimator).
        z, ok, msg = stages.refine(full, z, spp, 40, "final", frac=0.25, each=spp, one_step=ONE_STEP)
        lens = coords.to_lens_np(z)
        if not all(math.isfinite(x) for x in lens):
            raise FloatingPointError("fit: the solver produced a non-finite estimate")
        # Uncertainty at the optimum, from independent samples: the paired stage's last
        # evaluation carries them when that stage converged (after a failed stage it may
        # lie elsewhere); otherwise two Jacobians and a residual at fresh seeds.
        cov, gram = (run.pair_covariance(full, at=lens) if stages.paired and ok else None) or (None, None)
        paired_cov = cov is not None
        gain = full.gain(run.last[2]) if paired_cov else None
        if cov is None:
            from .render import jacobian, render
            kw = dict(focus_dist=lens[0], defocus_angle=lens[1], spp=spp, integrator=integrator)
            if edges is not True:
                kw["edges"] = edges
            _, jac = jacobian(scene, seed=_seeds(seed, 50), **kw)
            _, jac2 = jacobian(scene, seed=_seeds(seed, 52), **kw)
            img = render(scene, seed=_seeds(seed, 51), focus_dist=lens[0], defocus_angle=lens[1], spp=spp,
                         integrator=integrator)
            run.renders += 3
            gain = full.gain(img)
            resid = full.residual(img)
            jac, jac2 = (j.astype(np.float64) * gain[:, None] for j in (jac, jac2))
            cov = covariance(jac, resid, weight, jac2)
            gram = np.einsum("hwck,hwcl->kl", jac * weight[..., None], jac2 * weight[..., None])
            gram = 0.5 * (gram + gram.T)
        se = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.array([np.inf, np.inf])
        _identifiability(scene, lens, se, cov, gram, depths, warnings)
        blur_z = _blur_warning(run, full, gain, warnings) if paired_cov else None  # needs the final pair
        converged = bool(ok)
        message = f"{msg}; rendered with {integrator_note}"
        if fit_gain and gain is not None:
            message += f"; {_GAIN_TAG}" + "/".join(f"{g:.4f}" for g in gain)
        if blur_z is not None:
            message += f"; {_BLUR_TAG}{blur_z:+.1f}"
    finally:
        run.bar.close()
        from .render import set_lens
        set_lens(scene, focus_dist=f0, defocus_angle=a0)
    return FitResult(focus_dist=lens[0], defocus_angle=lens[1], focus_dist_stderr=float(se[0]),
                     defocus_angle_stderr=float(se[1]), converged=converged, message=message, warnings=warnings,
                     history=run.history, renders=run.renders, wall_time_s=time.perf_counter() - run.t0)


def _merge_basins(level, zs, spp, seed, coords, integrator, run, near=COARSE_NEAR):
    """Candidates near each other with no loss barrier between them are one basin: the better of each such pair is kept.

    Two coarse ends within ``near`` (internal units) are compared with the
    coarse loss (common random numbers) at their midpoint: a twin across a
    depth has a barrier between, two ends of one basin have none. Ends further
    apart are all kept, barrier or not: the coarse level's valley of equal
    blur can hold the truth and its twin with no barrier between them, at
    losses equal within its noise (box_wall at (8, 2), seed 1: ends at focus
    11 and 8.5; full resolution tells them apart). Up to three coarse renders
    per pair.
    """
    from .render import render
    s = _seeds(seed, 3)

    def loss(z):
        f, a = coords.to_lens_np(z)
        r = level.residual(render(level.scene, focus_dist=f, defocus_angle=a, spp=spp, seed=s, integrator=integrator))
        run.renders += 1
        run.log("render", (f, a), float(np.sum(r * r) / level.n_used))
        return run.history[-1]["loss"]

    run.stage = "merge"
    kept = []  # [(loss, z)]
    for z in zs:
        lz = loss(z)
        for i, (lk, zk) in enumerate(kept):
            if _dist(z, zk) >= near:
                continue
            if loss(0.5 * (np.asarray(z) + np.asarray(zk))) <= max(lz, lk):
                if lz < lk:
                    kept[i] = (lz, z)
                break
        else:
            kept.append((lz, z))
    return [z for _, z in kept]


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


def _blind_search(level, coords, depth_range, spp, seed, run, integrator, n_s=GRID_SHAPE[0], n_v=GRID_SHAPE[1]):
    """Grid over scaled inverse focus and log tan(angle/2) at the coarse level; up to three starts.

    One render per grid point with common random numbers (plain L2: its noise
    bias towards less blur is far smaller than the grid spacing; the
    refinement stages remove it), all in one launch
    (:func:`thinlens.render.render_lenses`: the renders are small, and launched
    one by one their fixed overhead cost several renders at the final settings).
    """
    from .render import film_size, render_lenses, sensor_of
    z_lo, z_hi = depth_range
    s_grid = np.linspace(coords.z_ref / (30 * z_hi), coords.z_ref / (0.5 * z_lo), n_s)
    h, w = film_size(level.scene)
    x_fov = float(np.asarray(sensor_of(level.scene).x_fov).ravel()[0])
    pix = 2 * math.tan(math.radians(x_fov) / 2) / (w * level.factor)  # full-resolution pixel
    t_grid = np.geomspace(0.15 * pix, 0.9, n_v)  # up to ~84 degrees: wide apertures in shallow scenes
    v_grid = np.log(t_grid)
    lenses = [coords.to_lens_np((s, v)) for s in s_grid for v in v_grid]
    imgs = render_lenses(level.scene, lenses, spp=spp, seed=_seeds(seed, 0), integrator=integrator)
    L = np.empty((n_s, n_v))
    run.stage = "blind"
    for idx, (lens, img) in enumerate(zip(lenses, imgs)):
        r = level.residual(img)
        L.flat[idx] = float(np.sum(r * r) / level.n_used)
        run.renders += 1
        run.iteration = idx
        run.log("render", lens, L.flat[idx])
    return [np.array([s_grid[i], v_grid[j]]) for i, j in _grid_candidates(L)]


def _grid_candidates(L: np.ndarray, most: int = 3, within: float = 1.5, pinhole_like: float = 0.98):
    """Grid points (i over focus, j over aperture) to start from: best first, focus rows >= 2 apart.

    A twin's basin and the truth's can merge into one valley on a coarse grid
    (box_wall at (8, 2): the truth is a shoulder of the twin's valley, no
    local minimum), so the starts are the best points of distinct focus rows,
    not local minima. Left out: points more than ``within`` times the best
    loss, and points no better than the smallest aperture of their row (the
    flat no-blur plateau, where a minimum is only noise).
    """
    order = sorted(((L[i, j], i, j) for i in range(L.shape[0]) for j in range(L.shape[1])))
    best = order[0][0]
    chosen = [order[0][1:]]
    for l, i, j in order[1:]:
        if len(chosen) >= most or l > within * best:
            break
        if l >= pinhole_like * L[i, 0] or any(abs(i - c[0]) < 2 for c in chosen):
            continue
        chosen.append((i, j))
    return chosen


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


#: How fit()'s message reports the exposure gains and the blur score (read back by the functions below).
_GAIN_TAG, _BLUR_TAG = "exposure fitted: target / render gain ", "depth-independent blur: score test z="


def _tagged(message: str, tag: str):
    return message.split(tag, 1)[1].split(";", 1)[0] if tag in message else None


def reported_gains(result) -> np.ndarray | None:
    """The per-channel exposure gains a :class:`FitResult`'s message reports (None: exposure fixed)."""
    text = _tagged(result.message, _GAIN_TAG)
    return None if text is None else np.array([float(g) for g in text.split("/")])


def reported_blur_z(result) -> float | None:
    """The blur score test's z a :class:`FitResult`'s message reports (None: not run, scalar solvers)."""
    text = _tagged(result.message, _BLUR_TAG)
    return None if text is None else float(text)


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
