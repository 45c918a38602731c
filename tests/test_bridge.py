"""The JAX bridge: jit, jvp/linearize, vjp/grad, jacfwd/jacrev, vmap, against thinlens.jacobian."""
import subprocess
import sys

import numpy as np
import pytest

import thinlens as tl

jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

from thinlens.bridge import lens_image  # noqa: E402

P = (4.0, 3.0)


@pytest.fixture(scope="module")
def setup(example):
    s = example("tilted_plane", width=16, height=12, spp=8)
    img, J = tl.jacobian(s, focus_dist=P[0], defocus_angle=P[1], seed=3)
    return s, lens_image(s, seed=3), img, J


def test_primal_under_jit(setup):
    s, f, img, _ = setup
    out = jax.jit(f)(jnp.array(P))
    assert out.shape == img.shape and out.dtype == jnp.float32
    assert np.array_equal(np.asarray(out), tl.render(s, focus_dist=P[0], defocus_angle=P[1], seed=3))


def test_jacfwd_jacrev_match_jacobian(setup):
    _, f, _, J = setup
    p = jnp.array(P)
    assert np.allclose(jax.jacfwd(f)(p), J, atol=1e-6)
    assert np.allclose(jax.jacrev(f)(p), J, atol=1e-6)
    assert np.allclose(jax.jit(jax.jacrev(f))(p), J, atol=1e-6)


def test_jvp_linearize_vjp_grad(setup):
    _, f, img, J = setup
    p, t = jnp.array(P), jnp.array([0.3, -2.0])
    y, dy = jax.jvp(f, (p,), (t,))
    assert np.allclose(dy, J @ np.asarray(t), atol=1e-6)
    y2, lin = jax.linearize(f, p)
    assert np.allclose(lin(t), dy, atol=1e-6) and np.array_equal(y, y2)
    w = np.random.default_rng(0).standard_normal(img.shape).astype(np.float32)
    _, vjp = jax.vjp(f, p)
    assert np.allclose(vjp(jnp.asarray(w))[0], np.einsum("hwc,hwck->k", w, J), rtol=1e-5, atol=1e-6)
    g = jax.grad(lambda q: jnp.sum(f(q) ** 2))(p)
    assert np.allclose(g, 2 * np.einsum("hwc,hwck->k", img, J), rtol=1e-4)


def test_vmap_is_sequential_renders(setup):
    s, f, _, _ = setup
    ps = jnp.array([P, (2.0, 5.0)])
    out = jax.vmap(f)(ps)
    assert out.shape[0] == 2
    assert np.array_equal(np.asarray(out[1]), tl.render(s, focus_dist=2.0, defocus_angle=5.0, seed=3))


def test_decorrelated_jacobian_seed(setup):
    s, _, img, J = setup
    g = lens_image(s, seed=3, jac_seed=4)
    y, dy = jax.jvp(g, (jnp.array(P),), (jnp.array([1.0, 0.0]),))
    assert np.allclose(np.asarray(y), img, atol=1e-6)  # primal from seed 3 (jacobian sums in another order)
    _, J4 = tl.jacobian(s, focus_dist=P[0], defocus_angle=P[1], seed=4)
    assert np.allclose(dy, J4[..., 0], atol=1e-6) and not np.allclose(dy, J[..., 0])


def test_forward_only_use_does_not_import_jax():
    code = ("import sys, thinlens as tl; from thinlens.scenes import example_path;"
            "s = tl.load_scene(example_path('spheres'), width=8, height=8, spp=1);"
            "tl.render(s, focus_dist=5.0, defocus_angle=1.0); tl.jacobian(s, focus_dist=5.0, defocus_angle=1.0);"
            "print('jax' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("False")
