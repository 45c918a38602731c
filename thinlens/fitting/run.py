"""Book-keeping of one fit: renderer calls, history, progress, the last evaluation's pieces; the Monte Carlo seeds."""
from __future__ import annotations

import time

import mitsuba as mi
import numpy as np

from .diagnostics import blur_columns, blur_step, shape_misfit
from .level import Level, profile_gain
from .uncertainty import _pair_arrays, covariance_of_pair, monte_carlo_covariance, pair_variance


class Run:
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
        self._last_blur = None
        self.step_start = 0  # history index of the current solver step's first evaluation

    def counter(self, level: Level):
        """Host-side hook of the bridge: every renderer call becomes a history entry."""
        def count(kind, params, imgs, jacs=None):
            self.renders += 2 if kind == "pair" else 1
            r = level.residual(imgs)
            r = r.mean(axis=0) if kind == "pair" else r
            self.log(kind, params, float(np.sum(r * r) / level.n_used))
            self.last = (kind, params, imgs, jacs)
            self._last_arrays = self._last_blur = None
        return count

    def _pair(self, level: Level):
        """:func:`_pair_arrays` of the latest call under ``level``'s weights if it was a pair with Jacobians (else
        None), built once per call and level."""
        if self.last is None or self.last[0] != "pair" or self.last[3] is None:
            return None
        if self._last_arrays is None or self._last_arrays[0] is not level:
            gain = level.gain(self.last[2]) if level.fit_gain else None
            self._last_arrays = (level, _pair_arrays(self.last[3], self.last[2], level.target, level.weight,
                                                     gain=gain))
            self._last_blur = None
        return self._last_arrays[1]

    def pair_images(self, level: Level) -> np.ndarray:
        """The latest call's two renders (2, H, W, C), float64, with the exposure (:meth:`Level.gain`) applied."""
        return np.asarray(self.last[2], dtype=np.float64) * level.gain(self.last[2])

    def blur_pair(self, level: Level):
        """:meth:`_pair` with the target's blur a third column (:func:`blur_columns`), built once per call."""
        arrays = self._pair(level)
        if arrays is None:
            return None
        if self._last_blur is None:
            imgs = self.pair_images(level)
            cols = blur_columns(arrays[0], arrays[1], imgs[0], imgs[1], level.weight)
            if level.fit_gain:  # the blur's column profiled as the lens' are (_pair_arrays)
                cols = tuple(profile_gain(c, 0.5 * (imgs[0] + imgs[1]), level.weight) for c in cols)
            self._last_blur = (*cols, *arrays[2:])
        return self._last_blur

    def lens_step(self, at) -> np.ndarray:
        """The lens ``at`` minus the latest call's: where the one-step estimate lies from the evaluated lens."""
        return np.asarray(at, dtype=np.float64) - np.asarray(self.last[1], dtype=np.float64)

    def pair_covariance(self, level: Level, at):
        """:func:`covariance_pair` of the latest call if it was a pair with Jacobians (else None), at the lens ``at``.

        ``at`` (focus_dist, defocus_angle): where the covariance is for -- the
        one-step estimate lies a Newton step from the evaluated lens, and the
        estimating function's cluster terms are carried there to first order.
        """
        arrays = self._pair(level)
        if arrays is None:
            return None
        return covariance_of_pair(*arrays, step=self.lens_step(at), jackknife=self.jackknife)

    def filter_shape_z(self, level: Level):
        """:func:`shape_misfit` of the latest call if it was a pair with Jacobians (else None)."""
        arrays = self.blur_pair(level)
        if arrays is None:
            return None
        imgs = self.pair_images(level)
        return shape_misfit(*arrays, imgs[0], imgs[1], level.weight)

    def blur_step(self, level: Level, at):
        """:func:`blur_step` of the latest call if it was a pair with Jacobians (else None), from the lens ``at``."""
        arrays = self.blur_pair(level)
        return None if arrays is None else blur_step(*arrays, step=self.lens_step(at), jackknife=self.jackknife)

    def pair_loss(self, level: Level):
        """The latest pair call's corrected loss, its Monte Carlo variance and Newton decrement (else None).

        Loss L = mean((I_a - T)(I_b - T)) (no variance term), its Monte Carlo
        variance from :func:`pair_variance`.
        The decrement g^T A^+ g / 2 (per pixel) of the estimating equation is
        the loss reduction that Newton's quadratic model predicts to the root.
        """
        arrays = self._pair(level)
        if arrays is None:
            return None
        Ja, Jb, ra, rb = arrays
        n = level.n_used
        var = pair_variance(ra, rb) / n ** 2
        g = np.einsum("hwck,hwc->k", Jb, ra) + np.einsum("hwck,hwc->k", Ja, rb)
        A = np.einsum("hwck,hwcl->kl", Ja, Jb)
        lam, vec = np.linalg.eigh(A + A.T)
        inv = np.where(lam > 1e-12 * max(float(lam.max()), 1e-300), 1.0 / np.where(lam > 0, lam, 1.0), 0.0)
        decrement = 0.5 * float(g @ (vec * inv) @ vec.T @ g) / n
        return float(np.sum(ra * rb)) / n, var, decrement

    def noise_covariance(self, level: Level):
        """:func:`monte_carlo_covariance` of the latest call if it was a pair with Jacobians (else None)."""
        arrays = self._pair(level)
        return None if arrays is None else monte_carlo_covariance(*arrays)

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
    """The ``k``-th Monte Carlo seed of a fit with base ``seed``. Each stage draws its own indices, so that
    no two stages' renders share random numbers: the scale's Jacobian 1; the refinement 40-43 (pairs 2k, 2k+1 of
    k = 20, 21), the final rounds 80-103 (k = 40 + 2 round, and + 1); the uncertainty 50-52; the ranking 64-69;
    the corner test 60-63; the noise weights 70, 71; the Jacobian's trial 110-113; the search and zoom
    from bases of their own (100, 200 + round)."""
    return int(mi.sample_tea_32(int(seed) & 0xFFFFFFFF, k)[0])


def stage_stats(run) -> list:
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
