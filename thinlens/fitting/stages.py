"""The fit's stages after the checks: starts, unbiased refinement, the final stage with the precision goal, uncertainty
(the verdict on them: :mod:`.verdict`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from ..bridge import NullRenderer, Renderer
from ..camera import film_size, sensor_of
from .checks import _Problem
from .choice import choose, revise
from .config import FitConfig
from .coords import Coords
from .diagnostics import _blur_warning
from .level import Level, profile_gain
from .objectives import _estimating, _loss_corrected, _loss_plain, _residual_single
from .ranking import decide
from .result import PARAMS
from .run import Run, _seeds
from .search import global_search
from .solve import _dist, moved_less_than, solve
from .stopping import within_noise
from .twins import twins
from .uncertainty import cluster_count, covariance, covariance_of_pair, t_threshold, weighting_gap
from .weights import noise_weights


def warm_up(level, coords, rtol, atol):
    """A thread compiling the paired Newton step for this image shape while the global stage renders.

    JAX cannot keep a step with host callbacks in its persistent cache, so
    every process compiles it (several seconds; the first fit of a process
    cost twice a warm one). The step is compiled on a renderer of zeros: the
    jit cache is keyed by shapes, not values, and :func:`solve` reuses it.
    Errors are left to the real stage.
    """
    import threading

    def work():
        r = NullRenderer(level.scene)
        args = (jnp.asarray(r.ctl(0, 1, 1)), jnp.asarray(coords.z_ref), jnp.asarray(level.target),
                jnp.asarray(level.weight), jnp.asarray(1.0), jnp.asarray(level.fit_gain))
        try:
            solve("newton", _estimating(), np.array([1.0, -3.0]), args, max_steps=1, rtol=rtol, atol=atol,
                   run=Run(False), stage="warm-up", coords=coords, settled=lambda a, b: True)
        except Exception:
            pass
    t = threading.Thread(target=work, name="thinlens-warm-up", daemon=True)
    t.start()
    return t


def _scale(level, z, coords, spp, seed, run, renderer):
    """The residual's Gauss-Newton scale c = |J_z|_F / sqrt(2) (normalised per pixel) at ``z``.

    Residuals are divided by c (and losses by c^2) so that solver damping and
    tolerances are scale-free; one Jacobian at the coarse level, shared by all stages.
    """
    f, a = coords.to_lens_np(z)
    _, jac = renderer.jacobian(f, a, _seeds(seed, 1), spp)
    run.renders += 1
    Jz = np.einsum("hwck,kl->hwcl", jac.astype(np.float64) * level.weight[..., None], coords.dlens_dz(z))
    c = math.sqrt(float(np.sum(Jz * Jz)) / level.n_used / 2.0)
    return c if c > 0 and math.isfinite(c) else 1.0


@dataclass
class _Stages:
    """The solver runs of one fit: a local solve, and the unbiased refinement at full resolution."""

    run: Run
    coords: Coords
    integrator: object
    edges: object
    method: str
    seed: int
    solver: str
    unbiased: bool
    max_steps: int
    rtol: float
    atol: float
    scale: float
    config: FitConfig = None
    blur: bool = False  # the target's blur a third parameter of the covariance (target_filter="estimate")
    methods: tuple = ()  # fit(jacobian="auto"): the Jacobians the precision rounds choose from (.choice)
    trials: list = field(default_factory=list)  # and the trials that chose ``method``

    @property
    def least_squares(self) -> bool:
        return self.solver in ("levenberg-marquardt", "gauss-newton")

    @property
    def paired(self) -> bool:
        """Refinement by Gauss-Newton on the paired residual (least-squares solvers, noise correction on)."""
        return self.least_squares and self.unbiased

    def _args(self, level, ctl, k):
        return (jnp.asarray(ctl), jnp.asarray(self.coords.z_ref), jnp.asarray(level.target),
                jnp.asarray(level.weight), jnp.asarray(k), jnp.asarray(level.fit_gain))

    def _renderer(self, level):
        return Renderer(level.scene, integrator=self.integrator, edges=self.edges, method=self.method,
                        counter=self.run.counter(level))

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
        settled = settled or moved_less_than(1e-4)
        return solve(solver, fn, z, args, max_steps=max_steps or self.max_steps, rtol=rtol or self.rtol, atol=self.atol,
                      lm_step0=self.config.lm_step0,
                      run=self.run, stage=name, coords=self.coords, settled=settled)

    def refine(self, level, z, spp, k, name, *, frac, each=None, one_step=0.0, max_rel=math.inf, floor=None,
               ends=()):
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
            settled = within_noise(self.run, level, self.coords, frac, one_step=one_step, floor=floor, ends=ends,
                                    near=self.config.same_root, drop=(self.config.drop_ratio, self.config.drop_se),
                                    max_rel=max_rel)
            zr, ok, msg = solve("newton", _estimating(), z0, args, max_steps=min(self.max_steps, 12), rtol=self.rtol,
                                 atol=self.atol, run=self.run, stage=stage, coords=self.coords,
                                 max_move=self.config.max_move, lm_step0=self.config.lm_step0, settled=settled)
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


def _starts(p: _Problem, full: Level, coords, depth_range, renderer, seed, run) -> list:
    """Where the refinement starts: ``init``, or the global search's starts (best first)."""
    if p.init is not None:
        return [coords.to_internal(*p.init)]
    x_fov = float(np.asarray(sensor_of(p.scene).x_fov).ravel()[0])
    pixel_tan = 2 * math.tan(math.radians(x_fov) / 2) / film_size(p.scene)[1]
    found = global_search(p.scene, p.target, p.weight, coords, depth_range, pixel_tan, renderer=renderer,
                          fit_gain=p.fit_gain, seed=seed, run=run, config=p.config.search)
    return found.starts


def refine_spp(p: _Problem) -> int:
    """The refinement's spp (two renders of half of it): spp/4, at least 8 (renders of 4 spp each: fewer make
    Newton's matrix too noisy)."""
    return max(8, p.spp // 4)


def _refine_starts(full, starts, stages, p: _Problem, seed, run, coords, renderer, depths):
    """The starts at full resolution and spp/4 with common seeds, then the twin of the best end (the lens
    that blurs the scene's depths alike, :mod:`.twins`) where no start reached it; the best by the
    corrected loss (its runner-up named in a warning when within noise). Returns (z, :func:`_mc_variances`
    of its end's last pair, or None)."""
    spp_b = refine_spp(p)
    cfg = p.config
    zs, floor, scored, best, mc_var = [], None, [], 0, []

    def one(z, name):
        nonlocal floor, best
        zr, ok_b, _ = stages.refine(full, z, spp_b, 20, name, frac=cfg.refine_frac,
                                    one_step=cfg.refine_step, floor=floor, ends=zs)
        if zr is None:
            return
        zs.append(zr)
        mc_var.append(_mc_variances(full, coords.to_lens_np(zr), run) if ok_b else None)
        pl = run.pair_loss(full)
        scored.append((run.pair_terms(full), pl[1]) if ok_b and pl is not None else None)
        if pl is not None and (floor is None or pl[0] < floor[0]):
            floor, best = pl, len(zs) - 1

    for ci, z in enumerate(starts):
        one(z, f"refine{ci}")
    if zs and cfg.twin_misfit:
        for ti, tw in enumerate(twins(depths, *coords.to_lens_np(zs[best]), max_misfit=cfg.twin_misfit)):
            zt = coords.to_internal(tw.focus_dist, tw.defocus_angle)
            if not any(_dist(zt, e) < cfg.same_root for e in zs):
                one(zt, f"twin{ti}")
    if not zs:
        return starts[0], None
    if len(zs) == 1:
        return zs[0], mc_var[0]
    ranked, gap, swamped = decide(full, zs, scored, spp_b, cfg.ambiguous, seed, coords, renderer, run,
                                  max_spp=p.max_spp)
    for _, z_s, _, v in swamped:
        f_s, a_s = coords.to_lens_np(z_s)
        p.warnings.append(f"noisy candidate set aside: focus_dist={f_s:.4g}, defocus_angle={a_s:.4g} had the lowest loss, "
                          f"within noise, but {math.sqrt(v / max(ranked[0][3], 1e-300)):.0f}x as noisy as this estimate's (a lens that "
                          "throws most rays past the scene?)")
    a0_, a1_ = coords.to_lens_np(ranked[0][1]), coords.to_lens_np(ranked[1][1])
    rel = abs(a0_[0] - a1_[0]) / a0_[0] + abs(a0_[1] - a1_[1]) / a0_[1]
    if gap < cfg.ambiguous and rel > 0.02:
        p.warnings.append(f"ambiguous: a second solution focus_dist={a1_[0]:.4g}, defocus_angle={a1_[1]:.4g} "
                          f"fits within noise ({gap:.1f} standard errors worse); "
                          f"the twin on the other side of a depth is not ruled out by this image")
    return ranked[0][1], next((v for e, v in zip(zs, mc_var) if e is ranked[0][1]), None)


def _mc_variances(full, lens, run):
    """(lens, the Monte Carlo variances of its estimate) from the latest pair call (:func:`monte_carlo_covariance`),
    or None."""
    noise = run.noise_covariance(full)
    return None if noise is None else (np.asarray(lens, dtype=np.float64), np.clip(np.diag(noise), 0, None))


def first_spp(p: _Problem, stages, mc_var) -> int:
    """The final stage's first spp: the fit's spp, or, where fit() was not given one, the fewest of spp/4
    times a power of two below it at which the refinement's end (``mc_var``: :func:`_mc_variances` of its last
    pair, two renders of spp/8) predicts both stderrs within ``FitConfig.spp_margin`` of the precision goal.

    The prediction is the Monte Carlo part, which falls as 1/spp. At the refinement's end, a step from its
    root, that part is high (the Jacobians' noise meets the systematic residual there, and at 4-8 spp a
    render the product of two renders' noise is not yet small): on the examples it was 1.2-3x the final
    stage's own stderr. The target's own noise is left to the precision rounds (:func:`_next_spp`), which
    raise the spp of a fit that misses the goal. A clean scene whose goal holds at a few spp pays for those;
    a noisy one starts at the fit's spp.
    """
    cfg = p.config
    if p.spp_given or not cfg.precision or not cfg.spp_margin or not stages.paired or stages.blur or mc_var is None:
        return p.spp
    lens, mc = mc_var
    goal = (cfg.spp_margin * cfg.precision * lens) ** 2
    spp = spp_b = refine_spp(p)
    while spp < p.spp:
        if np.all(np.isfinite(mc)) and np.all(mc * (spp_b / 2) / spp <= goal):
            return spp
        spp *= 2
    return p.spp


def _weighted(full, z, coords, p: _Problem, seed, run, renderer) -> Level:
    """``full`` with the noise weights of :mod:`.weights` from a pilot pair at the refined lens ``z`` (two renders
    of spp/2, seeds of their own) with ``FitConfig.noise_weights`` True, else ``full`` itself."""
    cfg = p.config
    if cfg.noise_weights is not True:
        return full
    f, a = coords.to_lens_np(z)
    spp = max(2, p.spp // 2)
    pair = np.stack([renderer.render(f, a, _seeds(seed, 70 + i), spp) for i in (0, 1)])
    run.renders += 2
    return _noise_level(full, pair, cfg)


def _noise_level(full, pair, cfg: FitConfig) -> Level:
    """``full`` with the noise weights of :mod:`.weights` from ``pair`` (2, H, W, C), two independent renders."""
    w = full.weight * noise_weights(pair, full.weight, radius=cfg.noise_radius, floor=cfg.noise_floor)
    return Level(full.scene, full.target, w, full.factor, full.fit_gain)


def _auto_weighted(full, p: _Problem, run) -> Level:
    """``full`` with noise weights from the latest pair (the first final round's, which missed the goal: the
    later rounds' renders have seeds of their own, so the weights are independent of what they weigh)."""
    if run._pair(full) is None:
        return full
    return _noise_level(full, run.pair_images(full), p.config)


def _flat(full, p: _Problem) -> Level:
    """``full`` with every used pixel alike (the problem's own mask)."""
    return Level(full.scene, full.target, p.weight, full.factor, full.fit_gain)


def _flat_pays(full, lens, p: _Problem, run) -> bool:
    """Whether the latest pair's estimate with every pixel alike has a smaller relative variance (the larger
    of the two parameters') than with ``full``'s noise weights: the weights did not pay here."""
    lens = np.asarray(lens, dtype=np.float64)
    cov_w, cov_f = (run.pair_covariance(level, at=lens) for level in (full, _flat(full, p)))
    if cov_w is None or cov_f is None:
        return False
    worst_w, worst_f = (float(np.max(np.diag(c[0]) / lens ** 2)) for c in (cov_w, cov_f))
    return bool(np.isfinite(worst_f) and (worst_f < worst_w or not np.isfinite(worst_w)))


def _final(full, z, stages, p: _Problem, run, corner, spp):
    """The final stage at ``spp`` (:func:`first_spp`; fresh seeds), then at more spp while the precision goal is not met
    (:func:`_next_spp`), or while ``corner(z, spp)`` (:func:`.verdict.corner_gap`; NaN: no corner to test) finds
    that the data do not yet prefer the estimate to the no-blur image: a subtle blur can meet the goal at
    an spp where the loss does not yet tell it from none (``precision`` 0 or None: one round, no more
    spp for either). With ``FitConfig.noise_weights`` "auto", the rounds after a first one that missed
    the goal are noise-weighted (:func:`_auto_weighted`), and go on with every pixel alike where a round
    finds that the weights did not pay (:func:`_flat_pays`; the last round's choice is
    :func:`_weighting`'s). Returns (z, ok, message, the last round's spp, corner z, its level)."""
    cfg = p.config
    auto = cfg.noise_weights == "auto" and not stages.blur and stages.paired
    limited = False  # whether the previous round found the target's own noise the limit
    for rnd in range(6):
        stage = "final" if rnd == 0 else f"final{rnd}"
        z, ok, msg = stages.refine(full, z, spp, 40 + 2 * rnd, stage, frac=0.25, each=spp, one_step=cfg.one_step,
                                   max_rel=cfg.one_step_max_rel)
        if not ok:
            return z, ok, msg, spp, math.nan, full
        before = limited
        nxt, limited = (_next_spp(full, z, stages, p, run, spp, before) if cfg.precision and stages.paired
                        else (None, False))
        if nxt is not None and auto and full.weight is not p.weight and _flat_pays(full, stages.coords.to_lens_np(z),
                                                                                     p, run):
            nxt_flat, limited = _next_spp(_flat(full, p), z, stages, p, run, spp, before)
            if nxt_flat is None:  # this pair's flat estimate meets the goal (:func:`_weighting` reports it)
                nxt = None
            else:  # the weights did not pay: the later rounds weigh every pixel alike
                full, nxt = _flat(full, p), nxt_flat
        if nxt is None or rnd == 5:
            c = corner(full, z, spp)
            if rnd == 5 or not cfg.precision or not (c <= cfg.corner_z) or spp >= p.max_spp:
                return z, ok, msg, spp, c, full
            nxt = min(p.max_spp, 4 * spp)
        elif rnd == 0 and auto:
            full = _auto_weighted(full, p, run)
        if len(stages.methods) > 1:
            _choose(full, z, stages, p, run, spp, rnd)
        spp = nxt


def _choose(full, z, stages, p: _Problem, run, spp, rnd):
    """``fit(jacobian="auto")``: after the first final round, the later rounds' Jacobian (:func:`.choice.choose`);
    after a later one, the choice again where the round's measured variance exceeds its trial's prediction
    (:func:`.choice.revise`, the scaled trial kept with the trials)."""
    lens = stages.coords.to_lens_np(z)
    goal = (0.9 * (p.config.precision or 0.0)) ** 2
    if rnd == 0:
        stages.method, stages.trials = choose(full, lens, stages.methods, integrator=stages.integrator,
                                              edges=stages.edges, seed=stages.seed, spp=spp, run=run, goal=goal,
                                              max_factor=p.max_spp / spp)
        return
    cov = run.pair_covariance(full, at=np.asarray(lens))
    if cov is None or not stages.trials:
        return
    measured = np.diag(cov[0]) / np.asarray(lens, dtype=np.float64) ** 2
    method, up = revise(stages.trials, stages.method, measured, spp, goal, p.max_spp / stages.trials[0].spp)
    if up is not None:
        stages.trials.append(up)
        stages.method = method


def _next_spp(full, z, stages, p: _Problem, run, spp, limited_before: bool):
    """(the next precision round's spp or None, whether this round found the target's own noise the limit).
    None: the goal met, no room left under ``max_spp``, or the target's own noise the limit in this round
    and the one before (``limited_before``; then with a warning).

    The round's stderrs split into the target's part, which more renders do
    not shrink, and the renders' Monte Carlo part (:func:`monte_carlo_covariance`),
    which falls as 1/spp: the next spp is the power-of-two multiple predicted
    to meet the goal, 2x or 4x. The split is a difference of two estimates
    from one pair, too noisy to stop on in one round: on Blender's image at
    the fit's spp it put the target's part of the angle's stderr at 1.3%, where
    the fit at 1024 spp ended at 0.13%. A round that finds the target the
    limit sends the next to 4x; two in a row stop the fit.
    """
    cfg = p.config
    lens = np.array(stages.coords.to_lens_np(z))
    lens_only = run.pair_covariance(full, at=lens)
    noise = run.noise_covariance(full)
    if lens_only is None or noise is None:
        return None, False
    total = run.blur_step(full, at=lens).covariance[:2, :2] if stages.blur else lens_only[0]
    var, mc = np.diag(total), np.clip(np.diag(noise), 0, None)
    goal = (0.9 * cfg.precision * lens) ** 2
    short = var > (cfg.precision * lens) ** 2
    if not np.any(short) or not np.all(np.isfinite(var)):
        return None, False
    own = np.clip(np.diag(lens_only[0]) - mc, 0, None)  # the target's noise (and any misfit): not the renders'
    if stages.blur:
        # The split is the lens-only one: with the blur's column D = Laplacian(I) / 2 the difference
        # of the pair's halves misses part of the noise products (D_a is correlated with r_a), and
        # the target's part looked 4x too large on a tilted plane. The rest of the profile
        # variance is taken for the renders'.
        mc = np.clip(var - own, 0, None)
    limited = bool(np.all(mc[short] < 0.25 * var[short]))
    if limited and limited_before:
        i = int(np.argmax(np.where(short, var / goal, 0)))
        if not any(w.startswith("precision: the target's own noise") for w in p.warnings):  # once, if the
            # corner test sends the stage on (:func:`_final`)
            p.warnings.append(f"precision: the target's own noise limits {PARAMS[i]} to a stderr of about "
                              f"{100 * math.sqrt(own[i]) / abs(lens[i]):.2g}%: more samples cannot reach "
                              f"{100 * cfg.precision:.2g}%")
        return None, True
    with np.errstate(all="ignore"):
        need = math.inf if limited else float(
            np.max(np.where(goal > own, mc * spp / np.maximum(goal - own, 1e-300), np.inf)))
    nxt = min(p.max_spp, spp * 2 ** min(2, max(1, math.ceil(math.log2(min(max(need / spp, 1.0), 2.0 ** 20))))))
    return (nxt if nxt > spp else None), limited


def _uncertainty(full, lens, stages, ok, p: _Problem, spp, seed, run, renderer) -> dict:
    """Covariance of the estimate (the final pair's cluster jackknife; fresh Jacobians after a failed stage),
    its stderrs, J^T J, the exposure gain and the blur score. With ``stages.blur`` the target's extra blur is a
    third parameter (:func:`blur_step`, from the final pair): the lens covariance is then its 2x2 block. Under
    noise weights, the estimate may be the flat one instead (:func:`_weighting`): ``lens`` is what is reported."""
    step = run.blur_step(full, at=lens) if stages.paired and ok and stages.blur else None
    cov, gram = ((step.covariance[:2, :2], step.gram[:2, :2]) if step is not None else
                 (run.pair_covariance(full, at=lens) if stages.paired and ok else None) or (None, None))
    paired = cov is not None
    weights, gap_z = ("flat" if full.weight is p.weight else "noise"), None
    if paired and step is None and weights == "noise":
        lens, cov, gram, weights, gap_z = _weighting(full, np.asarray(lens, dtype=np.float64), cov, gram, p, run)
    gain = full.gain(run.last[2]) if paired else None
    if cov is None:
        _, jac = renderer.jacobian(lens[0], lens[1], _seeds(seed, 50), spp)
        _, jac2 = renderer.jacobian(lens[0], lens[1], _seeds(seed, 52), spp)
        img = renderer.render(lens[0], lens[1], _seeds(seed, 51), spp)
        run.renders += 3
        gain = full.gain(img)
        # weighted as the residual is, and with the exposure fitted the profiled residual's (_pair_arrays)
        jac, jac2 = (j.astype(np.float64) * (full.weight[..., None] * gain[:, None]) for j in (jac, jac2))
        if full.fit_gain:
            jac, jac2 = (profile_gain(j, img * gain, full.weight, pair=False) for j in (jac, jac2))
        cov = covariance(jac, full.residual(img), np.ones_like(full.weight), jac2)
        gram = np.einsum("hwck,hwcl->kl", jac, jac2)
        gram = 0.5 * (gram + gram.T)
    se = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.array([np.inf, np.inf])
    blur_z = _blur_warning(run, full, p.warnings, p.config.blur_z) if paired else None  # needs the final pair
    shape_z = run.filter_shape_z(full) if step is not None else None
    return dict(lens=tuple(float(x) for x in lens), cov=cov, gram=gram, se=se, gain=gain, paired=paired,
                blur_z=blur_z, blur_step=step, shape_z=shape_z, weights=weights, gap_z=gap_z)


def _weighting(full, lens, cov, gram, p: _Problem, run):
    """The final pair's noise-weighted estimate checked against every pixel alike: (lens, cov, gram, weights, gap_z).

    Both are one-step estimates from the same renders (the flat one a Newton
    step of the flat estimating equation from the weighted estimate). Where
    they differ by more than ``FitConfig.weights_gap`` standard errors of
    their gap (:func:`weighting_gap`; as a normal's tail, against Student's t
    of the pixel clusters' degrees of freedom, :func:`t_threshold`), the target departs from the scene's
    renders beyond their noise, and which pixels the fit trusts moves the
    estimate: the flat estimate is reported, its covariance widened by the
    gap's outer product, with a warning. With ``FitConfig.noise_weights``
    "auto", the flat estimate is reported too where its relative variance
    is the smaller (the weights did not pay on this scene).
    """
    fa = run._pair(_flat(full, p))
    step = run.lens_step(lens)
    gap, gap_cov = weighting_gap(fa, run._pair(full), step)  # full last: later calls find its arrays built
    if not np.all(np.isfinite(gap)):
        return lens, cov, gram, "noise", None
    lens_f = lens + gap
    with np.errstate(all="ignore"):
        z = np.abs(gap) / np.sqrt(np.diag(gap_cov))
    gap_z = float(np.nanmax(z)) if np.any(np.isfinite(z)) else None
    # the gap's variance is from the pixel clusters' spread: Student's t with G - 1 degrees of freedom
    beyond = t_threshold(p.config.weights_gap, max(cluster_count(fa[0].shape) - 1, 1))
    if gap_z is not None and gap_z > beyond and np.all(lens_f > 0):
        cov_f, gram_f = covariance_of_pair(*fa, step=step + gap, jackknife=run.jackknife)
        p.warnings.append(f"misfit: the estimate depends on which pixels the fit trusts beyond noise (every pixel "
                          f"alike minus noise-weighted: focus_dist {gap[0]:+.3g}, defocus_angle {gap[1]:+.3g}, "
                          f"{gap_z:.1f} standard errors): the target departs from the scene's renders (another "
                          "renderer? a scene that differs?); the flat estimate is reported, its stderr widened by the gap")
        return lens_f, cov_f + np.outer(gap, gap), gram_f, "flat", gap_z
    near = np.all(np.abs(gap) <= p.config.one_step_max_rel * np.abs(lens))  # a one-step move (a flat valley's
    # null direction: an image that does not determine the lens sends it anywhere)
    if p.config.noise_weights == "auto" and near:  # the weights chosen for this fit: kept where they pay
        cov_f, gram_f = covariance_of_pair(*fa, step=step + gap, jackknife=run.jackknife)
        if np.max(np.diag(cov_f) / lens_f ** 2) < np.max(np.diag(cov) / lens ** 2):
            return lens_f, cov_f, gram_f, "flat", gap_z
    return lens, cov, gram, "noise", gap_z
