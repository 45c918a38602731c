"""The solve loop: optimistix stepped by hand, one history entry per iteration, compiled once per shape."""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .config import FitConfig
from .coords import Coords
from .objectives import _optimistix_solver
from .run import Run


@functools.cache
def _jitted_step():
    """One optimistix step and its termination test, compiled once per (solver, objective, shapes)."""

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
    dynamic, static = eqx.partition(state, eqx.is_array)
    static = _INIT_STATIC.setdefault(key, static)
    return eqx.combine(dynamic, static)


def solve(name, fn, z0, args, *, max_steps, rtol, atol, run: Run, stage: str, coords: Coords, settled,
           max_move=None, lm_step0=None):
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
    solver = _optimistix_solver(name, rtol, atol)
    step = _jitted_step()
    y = jnp.asarray(z0, dtype=jnp.float64)
    run.step_started()
    f_struct, aux_struct = jax.eval_shape(lambda y: fn(y, args), y)
    state = _reuse_static(solver.init(fn, y, args, {}, f_struct, aux_struct, frozenset()),
                          (name, rtol, atol, fn, jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), args)))
    if name == "levenberg-marquardt":
        import equinox as eqx
        lm_step0 = FitConfig().lm_step0 if lm_step0 is None else lm_step0
        state = eqx.tree_at(lambda s: s.search_state.step_size, state,
                            jnp.asarray(lm_step0, dtype=state.search_state.step_size.dtype))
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


def moved_less_than(xtol, times=2):
    """A ``settled`` test: the iterate moved less than ``xtol`` (internal units) ``times`` steps in a row."""
    count = [0]

    def settled(y_prev, y):
        count[0] = count[0] + 1 if _dist(y, y_prev) < xtol else 0
        return count[0] >= times
    return settled
