"""``fit(jacobian="auto")``: the precision rounds' lens Jacobian, the one that reaches the goal soonest here.

Neither estimator is ahead on every scene (docs/fit.md, "Which Jacobian"). ``ad`` is nearly noise-free between
silhouettes on `direct`-lit scenes, but misses the derivative of what its edge term does not trace: hard
shadows, the indirect light's edges, untraced shapes (information lost to the fit, not a bias: the estimating
equation holds for any Jacobian). ``flow`` carries every edge at about four paths a sample, with noise
wherever the rim's paths differ from the sample's. Which one costs less for a given stderr depends on the
scene and the lens, so it is measured where it pays: when the final stage's first round (with ``ad``) ends
short of the precision goal, a pair of Jacobians of each method at that round's root and spp (:func:`choose`)
gives the work of one Jacobian (:func:`_clock`) and the paired estimate's variance in three parts, the
target's (which more samples leave: larger for a Jacobian that misses part of the derivative), the renders'
through the mean Jacobian (falling as 1/spp) and the Jacobian's noise times the renders' (as 1/spp^2).
The method whose work to the goal is the smaller is the rounds' (:func:`best`), among those whose Gauss-Newton
matrix the pair knows to a fraction (:func:`bread_noise`: where it does not, the estimate is a ratio with a
noisy denominator, heavy-tailed, and the prediction fails). Each later round checks the prediction
(:func:`revise`): a round noisier than its trial said scales the trial up to it and chooses again. A fit that
meets its goal in the first round measures nothing.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import mitsuba as mi
import numpy as np

from .. import backend
from ..bridge import Renderer
from ..integrators import ad_trace
from ..render import METHODS, flow_applies
from .level import Level
from .run import Run, _seeds

#: ``fit(jacobian=AUTO)``: the precision rounds' method chosen by :func:`choose`.
AUTO = "auto"
JACOBIANS = (AUTO,) + METHODS
#: A trial predicts by the first-order sandwich, which holds while the method's Gauss-Newton matrix is known
#: to a fraction. Beyond a relative noise of BREAD_NOISE (:func:`bread_noise`) its inverse's second-order
#: term alone changes the variance by BREAD_NOISE^2 = 25%, and no method is switched to (the first round's
#: stays eligible). Measured at the trials' 64 spp, 3 pairs each: 0.04-0.16 where the prediction held
#: (shadow_point, garden_path, shapes_direct, both methods but AD on shadow_point, 0.25); on shapes_huge (a
#: blur of tens of px) flow 0.97, 21.8 and a matrix not positive definite (its trial's stderr 3.6x low), AD
#: 0.31-0.70.
BREAD_NOISE = 0.5
#: Interleaved pixel groups per axis for :func:`bread_noise` (n x n groups).
BREAD_GROUPS = 4
#: How far a trial's predicted variance runs low for either method, at most, as measured
#: (scripts/experiments/jacobian_choice.py, docs/fit.md: AD on shadow_point at 1024 spp, stderr 0.19%
#: predicted and 0.44% measured, (0.44 / 0.19)^2 = 5.4; 1.0-1.6x in stderr elsewhere). :func:`revise` takes
#: a round's excess up to it as common to both methods.
TRIAL_ERROR = 5.4


@dataclass(frozen=True)
class JacobianTrial:
    """One method's pair at the first round's root, ``spp`` a Jacobian: ``seconds`` of work for one Jacobian
    (with its image; :func:`_clock`), and the paired estimate's variance per parameter (focus_dist,
    defocus_angle), over its value squared, in three parts (:func:`choose`): ``rel_own``, the target's noise (and any misfit), which more
    samples leave; ``rel_first``, the renders' noise through the mean Jacobian, falling as 1/spp;
    ``rel_second``, the Jacobian's noise times the renders', falling as 1/spp^2. ``bread_noise``: the
    relative noise of the method's Gauss-Newton matrix in the pair (:func:`bread_noise`). ``scaled``: the factor a
    later round's measurement put on all three (:func:`revise`; 1 for the trial itself), ``at_spp`` that
    round's spp (0 for the trial itself)."""

    method: str
    spp: int
    seconds: float
    rel_own: tuple
    rel_first: tuple
    rel_second: tuple
    scaled: float = 1.0
    at_spp: int = 0
    bread_noise: float = 0.0

    def variance(self, factor: float) -> np.ndarray:
        """The relative variances at ``factor`` times ``spp``."""
        return (np.asarray(self.rel_own) + np.asarray(self.rel_first) / factor
                + np.asarray(self.rel_second) / factor ** 2)

    def spp_factor(self, goal: float) -> float:
        """The factor on ``spp`` at which both relative variances are within ``goal`` (at least 1; infinite
        where the target's part alone is not)."""
        own, a, b = (np.asarray(x) for x in (self.rel_own, self.rel_first, self.rel_second))
        if not (np.all(np.isfinite(own + a + b)) and np.all(own < goal)):
            return math.inf
        # the root x = 1/factor of b x^2 + a x = goal - own, per parameter
        c = goal - own
        x = np.where(b > 0, 2 * c / (a + np.sqrt(a * a + 4 * b * c)), c / np.maximum(a, 1e-300))
        return max(1.0, float(np.max(1.0 / x)))

    def to_dict(self) -> dict:
        return dict(method=self.method, spp=self.spp, seconds=self.seconds, rel_own=list(self.rel_own),
                    rel_first=list(self.rel_first), rel_second=list(self.rel_second), scaled=self.scaled,
                    at_spp=self.at_spp, bread_noise=self.bread_noise)


def best(trials, goal: float, max_factor: float) -> int:
    """The index of the trial that meets a relative variance ``goal`` on both parameters within ``max_factor``
    times its spp in the least time (seconds x :meth:`JacobianTrial.spp_factor`); where none can, the one
    that comes nearest at ``max_factor`` (:meth:`JacobianTrial.variance`); the first on ties and where nothing
    is finite. Only the first trial (the first round's method) and those whose :func:`bread_noise` is within
    BREAD_NOISE are eligible: the others' predictions do not hold."""
    ok = [i for i, t in enumerate(trials) if i == 0 or t.bread_noise <= BREAD_NOISE]
    cost = {i: trials[i].seconds * f if (f := trials[i].spp_factor(goal)) <= max_factor else math.inf for i in ok}
    if any(math.isfinite(c) for c in cost.values()):
        return min(ok, key=lambda i: (cost[i], i))
    near = {i: float(np.max(trials[i].variance(max_factor))) for i in ok}
    return min(ok, key=lambda i: (near[i] if math.isfinite(near[i]) else math.inf, i))


def bread_noise(Ja, Jb, groups: int = BREAD_GROUPS) -> float:
    """The relative noise of a pair's Gauss-Newton matrix A = sym(sum J_a J_b^T) (2 x 2): the RMS of
    A^-1/2 dA A^-1/2 (Frobenius), dA its noise, from the spread of ``groups``^2 interleaved pixel groups'
    sums (pixel (i, j) in group (i mod n, j mod n): the groups see the same image, so their sums differ by
    the noise; each group's deviation from A / n^2, times n, is one draw of dA). Infinite where A is not
    positive definite. ``Ja``, ``Jb``: (H, W, C, 2), independent."""
    x = 0.5 * (np.einsum("hwck,hwcl->hwkl", Ja, Jb) + np.einsum("hwck,hwcl->hwkl", Jb, Ja))
    A = x.sum((0, 1))
    ev, V = np.linalg.eigh(A)
    if not (np.all(np.isfinite(ev)) and ev.min() > 0):
        return math.inf
    W = V @ np.diag(ev ** -0.5) @ V.T
    parts = group_sums(x, groups)
    g = len(parts)
    dev = [W @ (part - A / g) @ W for part in parts]
    return float(math.sqrt(g / (g - 1) * sum(float(np.sum(d * d)) for d in dev)))


def group_sums(x: np.ndarray, groups: int = BREAD_GROUPS) -> np.ndarray:
    """Sums of per-pixel terms ``x`` (H, W, ...) over ``groups``^2 interleaved pixel groups (pixel (i, j) in
    group (i mod n, j mod n)): (groups^2, ...)."""
    return np.array([x[i::groups, j::groups].sum((0, 1)) for i in range(groups) for j in range(groups)])


def _scaled(t: JacobianTrial, rho: float, at_spp: int) -> JacobianTrial:
    """``t`` with its three parts times ``rho`` (infinite for an infinite ``rho``)."""
    scale = (lambda x: rho * x) if math.isfinite(rho) else (lambda x: math.inf)  # noqa: E731
    return replace(t, rel_own=tuple(map(scale, t.rel_own)), rel_first=tuple(map(scale, t.rel_first)),
                   rel_second=tuple(map(scale, t.rel_second)), scaled=t.scaled * rho, at_spp=int(at_spp))


def revise(trials, method: str, measured, spp: int, goal: float, max_factor: float):
    """After a precision round with ``method`` at ``spp``: (the method :func:`best` picks once ``method``'s
    latest trial is scaled up to the round's measured relative variances ``measured`` (the paired estimate's,
    per parameter), that scaled trial; or None in its place where the round is within the prediction).

    A trial is one pair at the first round's spp: a Jacobian whose noise is heavy-tailed (flow on a blur of
    tens of pixels) can show a small spread there and a large one in the next round; the round's own
    measurement, at more samples, then stands in for the trial's. Only upward: a round below the prediction
    leaves the choice as it was. The trials' predictions run low for both methods, by up to TRIAL_ERROR in
    variance: so much of the excess is taken as common, and the other methods' unmeasured trials are
    scaled by it too; only the excess beyond it is the method's own. ``max_factor``: the budget over the
    trials' spp, as for :func:`best`."""
    latest = {t.method: t for t in trials}  # the newest trial of each method, in the order first tried
    t = latest[method]
    with np.errstate(all="ignore"):
        rho = float(np.max(np.asarray(measured, dtype=np.float64) / t.variance(spp / t.spp)))
    if not rho > 1.0:  # NaN too: no measurement to go on
        return method, None
    up = _scaled(t, rho, spp)
    common = min(rho, TRIAL_ERROR)
    now = [up if m == method else (_scaled(o, common, 0) if o.at_spp == 0 else o) for m, o in latest.items()]
    return now[best(now, goal, max_factor)].method, up


def candidates(scene, integrator) -> tuple:
    """The methods that apply to this scene and integrator, ``ad`` first (the fit's up to the first final
    round): ``ad`` needs an AD variant and an integrator to trace (:func:`thinlens.integrators.ad_trace`),
    ``flow`` a box-filtered RGB film and a ray-sampling integrator (:func:`thinlens.render.flow_applies`)."""
    out = []
    if backend.is_ad_variant() and ad_trace(scene, integrator) is not None:
        out.append("ad")
    if flow_applies(scene, integrator):
        out.append("flow")
    return tuple(out)


def first_order(J, D, s) -> np.ndarray:
    """(J^T D)^-1 (sum_e J_e J_e^T s_e) (D^T J)^-1 (2 x 2, lens units): the covariance of the root of
    sum_e J_e r_e = 0 under residual noise of variance s_e per element, D the model's derivative.
    ``J``, ``D``: pairs (a, b) of weighted Jacobians (H, W, C, 2), J_a independent of J_b and D_b, J_b of D_a,
    so that each product is unbiased; ``s`` (H, W, C) independent of both (J = D: the Gauss-Markov bound)."""
    Ja, Jb = J
    Da, Db = D
    A = 0.5 * (np.einsum("hwck,hwcl->kl", Ja, Db) + np.einsum("hwck,hwcl->kl", Jb, Da))
    B = 0.5 * (np.einsum("hwck,hwcl,hwc->kl", Ja, Jb, s) + np.einsum("hwck,hwcl,hwc->kl", Jb, Ja, s))
    with np.errstate(all="ignore"):
        try:
            Ai = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return np.full((2, 2), np.inf)
    return Ai @ B @ Ai.T


def _clock() -> float:
    """Seconds of work: on the CPU backend this process's CPU time (every thread's: a shared machine's other
    load moves it less than the wall clock), else the wall clock (the GPU's work is not the process's)."""
    return time.process_time() if mi.variant().startswith("llvm") else time.perf_counter()


def _pair(level: Level, lens, renderer: Renderer, seeds, spp: int, run: Run):
    """A pair of ``renderer``'s Jacobians at ``lens`` with ``seeds``: (seconds of the second, its weighted
    arrays (J_a, J_b, r_a, r_b), its Monte Carlo covariance). The pair becomes ``run``'s latest call (its
    history, its renderer count)."""
    f, a = (float(x) for x in lens)
    out, seconds = [], []
    for s in seeds:
        t = _clock()
        out.append(renderer.jacobian(f, a, s, spp))
        seconds.append(_clock() - t)
    renderer.notify("pair", f, a, np.stack([o[0] for o in out]), np.stack([o[1] for o in out]))
    return seconds[1], run._pair(level), run.noise_covariance(level)


def choose(level: Level, lens, methods, *, integrator, edges, seed: int, spp: int, run: Run, goal: float,
           max_factor: float):
    """(the method of ``methods`` whose trial at ``lens`` and ``spp`` is :func:`best` for the relative variance
    ``goal`` within ``max_factor`` x ``spp``, every :class:`JacobianTrial`). The last pair is ``run``'s latest
    call.

    Each method's pair has seeds of its own (110 + 2i and 111 + 2i of ``seed``, which no stage uses). The
    model's derivative D is ``flow``'s (unbiased on every scene, ``docs/jacobian.md``). With G = :func:`first_order` of a method's
    Jacobians, D and s_e, the renders' per-element variance at ``spp`` from the other method's pair
    ((q_a - q_b)^2 / 2: independent of this method's Jacobians):

    - the renders' part through the mean Jacobian is G / 2 (both halves of the paired equation carry it),
      the rest of the pair's Monte Carlo variance (:func:`.uncertainty.monte_carlo_covariance`) is the
      Jacobian's noise times the renders' (which a noisy Jacobian has much of at low spp);
    - the target's part is kappa G, the target's noise taken as the renders' scaled by one factor, kappa =
      the mean squared residual at the root over the mean s_e (r_a r_b: the noise-corrected loss). Both
      means are over every element, so that kappa is known to a fraction even where the target's noise is a
      thirtieth of the renders' (the difference of the pair's total and Monte Carlo variances, which
      :func:`.stages._next_spp` splits at higher spp, is too noisy here to show it).
    """
    if "flow" not in methods or len(methods) != 2:
        raise ValueError(f"choose: needs 'flow' and one other method (flow's is the model's derivative), got {methods}")
    run.stage, run.iteration = "choose", 0
    pairs = {m: _pair(level, lens, Renderer(level.scene, integrator=integrator, edges=edges, method=m,
                                            counter=run.counter(level)),
                      (_seeds(seed, 110 + 2 * i), _seeds(seed, 111 + 2 * i)), spp, run)
             for i, m in enumerate(methods)}
    D = pairs["flow"][1][:2]
    lens = np.asarray(lens, dtype=np.float64)

    def rel(cov):
        ok = cov is not None and np.all(np.isfinite(cov))
        return np.clip(np.diag(cov), 0, None) / lens ** 2 if ok else np.full(2, np.inf)

    trials = []
    for m, (sec, arr, mc) in pairs.items():
        q = pairs[next(o for o in methods if o != m)][1][2:]
        s = 0.5 * (q[0] - q[1]) ** 2
        kappa = max(float(np.sum(arr[2] * arr[3])), 0.0) / max(float(np.sum(s)), 1e-300)
        g = rel(first_order(arr[:2], D, s))
        trials.append(JacobianTrial(m, int(spp), sec, *(tuple(float(x) for x in v)
                                                         for v in (kappa * g, g / 2, np.clip(rel(mc) - g / 2, 0, None))),
                                    bread_noise=bread_noise(*arr[:2])))
    return trials[best(trials, goal, max_factor)].method, trials
