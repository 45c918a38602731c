"""The solvers and their objectives: pure JAX functions of (z, args), what is rendered being data in args."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from .. import bridge
from .config import SOLVERS
from .coords import _to_lens
from .level import gains, profile_gain
from .uncertainty import _cap


def _optimistix_solver(name, rtol, atol):
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gauss-newton":
        # A truncated-SVD least-squares solve: no step along directions the image does not
        # determine (a single plane, a near-pinhole), where plain Gauss-Newton jumps off.
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.SVD(rcond=1e-3))
    if name == "newton":  # root finding, for the estimating equation of the unbiased refinement
        # rcond 1e-8, not 1e-3: with focus far behind every object only focus_dist * tan(angle/2) is well
        # determined, and the other direction's eigenvalue fell under 1e-3 of the first -- the solve took
        # no step along it and the stage "converged" 10% off, 4.9 stderr. Steps are capped (max_move).
        return optx.Newton(rtol=rtol, atol=atol, linear_solver=lx.SVD(rcond=1e-8))
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "nelder-mead":
        return optx.NelderMead(rtol=rtol, atol=atol)
    raise ValueError(f"solver: unknown value {name!r}; expected one of {', '.join(SOLVERS)}")


def _gain_jnp(imgs, target, weight, fit_gain):
    return jnp.where(fit_gain, gains(imgs, target, weight, jnp), 1.0)


def _residual_single(z, args):
    """Least squares on one render, g I(z) - T (g: :func:`gains`, differentiated through); its derivative
    from the Jacobian seed in ctl."""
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
    that of the joint problem in lens and gain. A takes in the gain's own
    derivative (:func:`thinlens.fitting.level.profile_gain`, as the covariance
    does): where defocus changes how much light the mask sees, the lens
    directions share the gain's, and without it A would overstate the
    curvature along them and Newton would stop short of the root. g keeps the
    unprojected J: with it, the pair's noise variance has no part in g.
    """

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
        # Newton's matrix with the gain's own derivative (g keeps J: its root is unbiased)
        mean = 0.5 * (imgs[0] + imgs[1])
        Jz = [jnp.where(fit_gain, profile_gain(Jz[i], mean, weight, xp=jnp), Jz[i]) for i in (0, 1)]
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
    ctl, z_ref, target, weight, k, fit_gain = args
    imgs = bridge.image_pair(_to_lens(z, z_ref), ctl, target.shape).astype(jnp.float64)
    r = (_gain_jnp(imgs, target, weight, fit_gain) * imgs - target[None]) * weight[None]
    return jnp.sum(r[0] * r[1]) * k, None


def _loss_plain(z, args):
    """mean((I - T)^2) of one render (biased towards less blur at low spp; for comparison)."""
    ctl, z_ref, target, weight, k, fit_gain = args
    img = bridge.image(_to_lens(z, z_ref), ctl, target.shape).astype(jnp.float64)
    r = (_gain_jnp(img, target, weight, fit_gain) * img - target) * weight
    return jnp.sum(r * r) * k, None
