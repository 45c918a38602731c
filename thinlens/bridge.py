"""The JAX bridge: a JAX function of the two lens parameters whose value is a Dr.Jit render.

``dr.wrap`` offers Dr.Jit-outside/JAX-inside, not this direction, so the
bridge is built from JAX's own parts:

- the primal is a ``jax.pure_callback`` that renders (``thinlens.render``);
- a ``jax.custom_jvp`` rule gets the image *and* its Jacobian from one more
  callback that reads only the parameters (``thinlens.jacobian``, Dr.Jit's
  forward-mode AD), and forms the tangent J·t in JAX.

Because the callback never sees the tangent, the rule is linear in it and JAX
can linearise and transpose it: the function works under ``jax.jit``,
``jax.jvp``, ``jax.linearize`` (optimistix's Gauss–Newton and
Levenberg–Marquardt), ``jax.vjp``/``jax.grad``/``jax.jacrev``, ``jax.jacfwd``
and ``jax.vmap`` (sequentially: one render per batch element).

Parameters are float64 on the JAX side (``jax_enable_x64`` is switched on by
importing this module); the renderer is float32.

``jac_seed`` may differ from ``seed``: the derivative then comes from
independent Monte Carlo samples. The rule is no longer the exact derivative
of the noisy primal, but its expectation is the derivative of the expected
image, which is what removes the noise bias of least-squares fits (see
``thinlens.fit``).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)


def lens_image(scene, *, spp=None, seed=0, jac_seed=None, integrator=None, edges=True, counter=None):
    """``f(params) -> image``: params = [focus_dist, defocus_angle] (world units, degrees).

    Returns a JAX function of a float array of shape (2,) giving the (H, W, C)
    float32 render of ``scene`` (a scene from ``thinlens.load_scene``) at
    ``spp`` samples per pixel with Monte Carlo seed ``seed``. Its JVP uses the
    Jacobian rendered with ``jac_seed`` (default: ``seed``). ``counter``, if
    given, is a callable invoked on the host as ``counter(kind, params, out)``
    with ``kind`` in {"render", "jacobian"} after each renderer call.
    Parameters outside the valid range (focus_dist <= 0, angle outside
    [0, 180), NaN) give NaN outputs rather than an exception, so that a solver
    can back off.
    """
    from .render import film_size, jacobian, render

    jac_seed = seed if jac_seed is None else jac_seed
    h, w = film_size(scene)
    c = _channels(scene)
    img_struct = jax.ShapeDtypeStruct((h, w, c), jnp.float32)
    jac_struct = jax.ShapeDtypeStruct((h, w, c, 2), jnp.float32)

    def _params(p):
        p = np.asarray(p, dtype=np.float64)
        return float(p[0]), float(p[1])

    def valid(f, a):
        return math.isfinite(f) and f > 0 and math.isfinite(a) and 0 <= a < 180

    def host_render(p):
        f, a = _params(p)
        if not valid(f, a):  # never raise inside a callback: a solver sees NaN and backs off
            return np.full(img_struct.shape, np.nan, np.float32)
        out = render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, integrator=integrator)
        if counter is not None:
            counter("render", (f, a), out)
        return out

    def host_jacobian(p):
        f, a = _params(p)
        if not valid(f, a):
            return np.full(img_struct.shape, np.nan, np.float32), np.full(jac_struct.shape, np.nan, np.float32)
        kw = dict(focus_dist=f, defocus_angle=a, spp=spp, seed=jac_seed, integrator=integrator)
        if edges is not True:
            kw["edges"] = edges
        img, jac = jacobian(scene, **kw)
        if jac_seed != seed:
            img = render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, integrator=integrator)
        if counter is not None:
            counter("jacobian", (f, a), img)
        return img, jac

    @jax.custom_jvp
    def f(params):
        return jax.pure_callback(host_render, img_struct, params, vmap_method="sequential")

    @f.defjvp
    def f_jvp(primals, tangents):
        (params,), (t,) = primals, tangents
        img, jac = jax.pure_callback(host_jacobian, (img_struct, jac_struct), params, vmap_method="sequential")
        tangent = jnp.einsum("hwck,k->hwc", jac.astype(t.dtype), t).astype(img.dtype)
        return img, tangent

    return f


def _channels(scene) -> int:
    """Channels of the developed image, from the film's pixel format (rgb: 3)."""
    from .render import sensor_of
    text = str(sensor_of(scene).film())
    for fmt, n in (("rgba", 4), ("rgb", 3), ("luminance_alpha", 2), ("luminance", 1)):
        if f"pixel_format = {fmt}," in text or f"pixel_format = {fmt}\n" in text:
            return n
    return 3
