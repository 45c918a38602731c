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

What is rendered (scene, integrator, seeds, spp) is *data*, not part of the
traced function: a :class:`Renderer` registers its scene under an integer
handle, and the callbacks receive ``ctl = [handle, seed, jac_seed, spp]`` as
an array. A jitted function of :func:`image` is therefore compiled once per
image shape and reused for every scene, seed and spp (the fit's stages and
successive fits share their compiled solver steps).

Parameters are float64 on the JAX side (``jax_enable_x64`` is switched on by
importing this module); the renderer is float32.

``jac_seed`` may differ from ``seed``: the derivative then comes from
independent Monte Carlo samples. The rule is no longer the exact derivative
of the noisy primal, but its expectation is the derivative of the expected
image, which is what removes the noise bias of least-squares fits (see
``thinlens.fit``). :func:`image_pair` and :func:`pair_data` render two
independent images I_a, I_b with their Jacobians, for estimators that pair
each image with the other's samples.
"""
from __future__ import annotations

import functools
import itertools
import math
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from .backend import new_scope
from .camera import film_size, sensor_of
from .edges import edge_spp
from .render import RenderError, _first_line, jacobian, render, render_windows

jax.config.update("jax_enable_x64", True)

_REGISTRY: "weakref.WeakValueDictionary[int, Renderer]" = weakref.WeakValueDictionary()
_ERRORS: list = []  # the renderer's errors inside callbacks, oldest first (see take_error)


def take_error():
    """The first renderer error raised inside a callback since the last call (a RenderError), or None."""
    err = _ERRORS[0] if _ERRORS else None
    _ERRORS.clear()
    return err
_HANDLES = itertools.count(1)


class Renderer:
    """The fit's one way to the renderer: a scene, its integrator and edge switch, under an integer handle.

    JAX's callbacks find it by its handle; the fit's other steps call its
    methods directly. Either way a renderer error is kept for
    :func:`take_error` and re-raised.

    ``counter``, if given, is called on the host after each renderer call as
    ``counter(kind, params, images, jacobians)``; kind is "render",
    "jacobian" or "pair" (images (2, H, W, C) and jacobians (2, H, W, C, 2),
    or None for a primal-only call).
    """

    def __init__(self, scene, *, integrator=None, edges=True, method="flow", counter=None):
        self.scene, self.integrator, self.edges, self.counter = scene, integrator, edges, counter
        self.method = method
        h, w = film_size(scene)
        self.shape = (h, w, _channels(scene))
        self.handle = next(_HANDLES)
        _REGISTRY[self.handle] = self

    def ctl(self, seed, jac_seed=None, spp=0) -> np.ndarray:
        """The control array of :func:`image`: [handle, seed, jac_seed, spp] (spp 0: the scene's)."""
        jac_seed = seed if jac_seed is None else jac_seed
        return np.array([self.handle, int(seed), int(jac_seed), int(spp or 0)], dtype=np.int64)

    # Callbacks run on JAX's threads: each renderer call is its own Dr.Jit scope. JAX reports an
    # exception inside one as its own runtime error with the traceback in the text; the renderer's
    # error is kept (take_error) so that the caller can raise it as one readable line.

    def _call(self, what, fn):
        new_scope()
        try:
            return fn()
        except Exception as e:
            _ERRORS.append(RenderError(f"{what}: {type(e).__name__}: {_first_line(e)}"))
            raise
        finally:
            new_scope()

    def render(self, f, a, seed, spp):
        return self._call(f"render at lens {_lens(f, a)}",
                          lambda: render(self.scene, focus_dist=f, defocus_angle=a, spp=spp or None, seed=seed,
                                         integrator=self.integrator))

    def jacobian(self, f, a, seed, spp):
        # the edge term at the pilot's fixed share of spp: a quieter Jacobian costs the fit more than it
        # saves (docs/fit.md, "Which Jacobian")
        kw = {"edge_spp": edge_spp(spp or sensor_of(self.scene).sampler().sample_count())}
        if self.edges is not True:
            kw["edges"] = self.edges
        return self._call(f"jacobian at lens {_lens(f, a)}",
                          lambda: jacobian(self.scene, focus_dist=f, defocus_angle=a, spp=spp or None, seed=seed,
                                           integrator=self.integrator, method=self.method, **kw))

    def windows(self, lenses, origins, size, seed, spp):
        """:func:`thinlens.render.render_windows` of the scene: (n_lenses, n_windows, h, w, C)."""
        return self._call(f"windows at {len(lenses)} lenses, the first {_lens(*lenses[0])}",
                          lambda: render_windows(self.scene, lenses, origins, size, spp=spp, seed=seed,
                                                 integrator=self.integrator))

    def notify(self, kind, f, a, imgs, jacs=None):
        if self.counter is not None:
            self.counter(kind, (f, a), imgs, jacs)


class NullRenderer(Renderer):
    """Zeros of the scene's image shape instead of renders: for compiling solver steps before the renders exist."""

    def render(self, f, a, seed, spp):
        return np.zeros(self.shape, np.float32)

    def jacobian(self, f, a, seed, spp):
        return np.zeros(self.shape, np.float32), np.zeros(self.shape + (2,), np.float32)


def _lens(f, a) -> str:
    return f"(focus_dist={f:.6g}, defocus_angle={a:.6g})"


def _unpack(p, ctl):
    p = np.asarray(p, dtype=np.float64)
    ctl = np.asarray(ctl)
    r = _REGISTRY.get(int(ctl[0]))
    if r is None:
        raise RuntimeError(f"bridge: no renderer registered under handle {int(ctl[0])}")
    return r, float(p[0]), float(p[1]), int(ctl[1]), int(ctl[2]), int(ctl[3])


def _valid(f, a):
    return math.isfinite(f) and f > 0 and math.isfinite(a) and 0 <= a < 180


def _nan(shape):
    return np.full(shape, np.nan, np.float32)


# Host callbacks. Never raise for a bad lens inside one: a solver sees NaN and backs off.

def _host_render(p, ctl):
    r, f, a, seed, _, spp = _unpack(p, ctl)
    if not _valid(f, a):
        return _nan(r.shape)
    out = r.render(f, a, seed, spp)
    r.notify("render", f, a, out)
    return out


def _host_jacobian(p, ctl):
    r, f, a, seed, jac_seed, spp = _unpack(p, ctl)
    if not _valid(f, a):
        return _nan(r.shape), _nan(r.shape + (2,))
    img, jac = r.jacobian(f, a, jac_seed, spp)
    if jac_seed != seed:
        img = r.render(f, a, seed, spp)
    r.notify("jacobian", f, a, img, jac)
    return img, jac


def _host_pair_render(p, ctl):
    r, f, a, seed_a, seed_b, spp = _unpack(p, ctl)
    if not _valid(f, a):
        return _nan((2,) + r.shape)
    out = np.stack([r.render(f, a, seed_a, spp), r.render(f, a, seed_b, spp)])
    r.notify("pair", f, a, out)
    return out


def _host_pair_jacobian(p, ctl):
    r, f, a, seed_a, seed_b, spp = _unpack(p, ctl)
    if not _valid(f, a):
        return _nan((2,) + r.shape), _nan((2,) + r.shape + (2,))
    (ia, ja), (ib, jb) = r.jacobian(f, a, seed_a, spp), r.jacobian(f, a, seed_b, spp)
    imgs, jacs = np.stack([ia, ib]), np.stack([ja, jb])
    r.notify("pair", f, a, imgs, jacs)
    return imgs, jacs


def _struct(shape):
    return jax.ShapeDtypeStruct(tuple(shape), jnp.float32)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def image(params, ctl, shape):
    """JAX: the render at params = [focus_dist, defocus_angle] of the renderer and seeds in ``ctl``.

    ``shape`` = the film's (H, W, C) (static); ``ctl`` from :meth:`Renderer.ctl`.
    """
    return jax.pure_callback(_host_render, _struct(shape), params, ctl, vmap_method="sequential")


@image.defjvp
def _image_jvp(shape, primals, tangents):
    (params, ctl), (t, _) = primals, tangents
    img, jac = jax.pure_callback(_host_jacobian, (_struct(shape), _struct(tuple(shape) + (2,))), params, ctl,
                                 vmap_method="sequential")
    return img, jnp.einsum("hwck,k->hwc", jac.astype(t.dtype), t).astype(img.dtype)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def image_pair(params, ctl, shape):
    """JAX: two independent renders [I_a, I_b] (seeds ctl[1], ctl[2]; ctl[3] spp each), shape (2, H, W, C).

    Each is differentiated with its own Jacobian, so that the loss
    mean((I_a - T)(I_b - T)), whose expectation has no variance term, is
    differentiated consistently.
    """
    return jax.pure_callback(_host_pair_render, _struct((2,) + tuple(shape)), params, ctl, vmap_method="sequential")


@image_pair.defjvp
def _image_pair_jvp(shape, primals, tangents):
    (params, ctl), (t, _) = primals, tangents
    imgs, jacs = pair_data(params, ctl, shape)
    return imgs, jnp.einsum("ihwck,k->ihwc", jacs.astype(t.dtype), t).astype(imgs.dtype)


def pair_data(params, ctl, shape):
    """JAX, as data (no derivative rule): ([I_a, I_b], [J_a, J_b]) of two independent Jacobian renders.

    Shapes (2, H, W, C) and (2, H, W, C, 2); seeds ctl[1], ctl[2], ctl[3] spp
    each. For functions that build their own derivative from the Jacobians
    (``thinlens.fitting``'s estimating equation) inside a ``custom_jvp`` rule.
    """
    return jax.pure_callback(_host_pair_jacobian, (_struct((2,) + tuple(shape)),
                                                   _struct((2,) + tuple(shape) + (2,))),
                             params, ctl, vmap_method="sequential")


def lens_image(scene, *, spp=None, seed=0, jac_seed=None, integrator=None, edges=True, method="flow", counter=None):
    """``f(params) -> image``: params = [focus_dist, defocus_angle] (world units, degrees).

    Returns a JAX function of a float array of shape (2,) giving the (H, W, C)
    float32 render of ``scene`` (a scene from ``thinlens.load_scene``) at
    ``spp`` samples per pixel with Monte Carlo seed ``seed``. Its JVP uses the
    Jacobian rendered with ``jac_seed`` (default: ``seed``). ``counter``: see
    :class:`Renderer`. Parameters outside the valid range (focus_dist <= 0,
    angle outside [0, 180), NaN) give NaN outputs rather than an exception,
    so that a solver can back off.
    """
    r = Renderer(scene, integrator=integrator, edges=edges, method=method, counter=counter)
    ctl = jnp.asarray(r.ctl(seed, jac_seed, spp))

    def f(params):
        _keep = r  # noqa: F841  the registry holds renderers weakly: this function keeps its own alive
        return image(params, ctl, r.shape)
    return f


def _channels(scene) -> int:
    """Channels of the developed image (the film's base channels: rgb 3, rgba 4, luminance 1, ...)."""
    return int(sensor_of(scene).film().base_channels_count())
