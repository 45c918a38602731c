#!/usr/bin/env python
"""Numerical stability matrix (issue 6): stiff and extreme cases of the lens, the renderer and the fit.

    python scripts/bench/stability.py --out DIR [--quick] [--only NAME[,NAME...]] [--list]

Every case runs the forward renderer, ``jacobian()`` and, where it applies,
``fit()``, and states beforehand what must happen: a finite result that
agrees with a reference, a ValueError naming the parameter, a warning that a
parameter is not identifiable, or a fit whose error is within what its own
stderr claims. Writes DIR/stability.csv and DIR/stability.md (case, inputs,
expected, actual, error, seconds, status) and exits 1 if any case ends wrong:
a NaN/Inf anywhere (image, Jacobian, estimate, stderr; an infinite stderr
only where the case expects 'not identifiable'), a crash, a case running past
its time budget, a wrong answer not flagged, or an expected error that did
not come.

Cases run one after another in a worker process; a case past its budget is
killed with its worker (status ``hang``) and the next case gets a fresh one.

``--quick``: 32x24 images, low spp, fits from a given init (never blind),
the subset marked quick (about 2-3 minutes on 2 cores; run by
tests/test_stability.py). The default: 48x32 images, more spp, the blind
fits (twin solutions) and the spp ladder.

Tolerances come from measurements, not guesses: comparisons with Mitsuba's
built-in ``thinlens`` use the same seed (the two agree to float rounding,
~1e-6 at ordinary lenses); fit errors are judged against the fit's own
stderr (a wrong answer is one outside K_SIGMA stderr with no warning).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import select
import subprocess
import sys
import time
import traceback
from pathlib import Path

#: A fit's error is "flagged" if its warnings say so; otherwise it must lie within K_SIGMA stderr.
K_SIGMA = 4.0

# --------------------------------------------------------------------------
# Case registry
# --------------------------------------------------------------------------

CASES = []


class Case:
    def __init__(self, name, fn, inputs, expected, quick, budget_quick, budget_full, group):
        self.name, self.fn, self.inputs, self.expected = name, fn, inputs, expected
        self.quick, self.budget_quick, self.budget_full, self.group = quick, budget_quick, budget_full, group

    def budget(self, quick):
        return self.budget_quick if quick else self.budget_full


def case(name, inputs, expected, *, quick=True, budget=(60, 180), group=""):
    def deco(fn):
        CASES.append(Case(name, fn, inputs, expected, quick, budget[0], budget[1], group))
        return fn
    return deco


class Wrong(Exception):
    """The case ended wrong (the message says how)."""


# --------------------------------------------------------------------------
# Configuration (set in the worker)
# --------------------------------------------------------------------------

CFG = dict(quick=True)


def size():
    return (32, 24) if CFG["quick"] else (48, 32)


def fwd_spp():
    return 4 if CFG["quick"] else 16


def fit_spp():
    return 16 if CFG["quick"] else 32


def target_spp():
    return 1024 if CFG["quick"] else 2048


# --------------------------------------------------------------------------
# Scenes built in Python (so that they can be scaled)
# --------------------------------------------------------------------------

_TEX = {}


def texture(seed=1, contrast=1.0):
    import mitsuba as mi
    from thinlens.scenes import smooth_noise_texture
    key = (seed, contrast)
    if key not in _TEX:
        t = smooth_noise_texture(128, seed)
        _TEX[key] = mi.Bitmap((0.5 + contrast * (t - 0.5)).astype("float32"))
    return _TEX[key]


def rect(z, half=(1.0, 1.0), tilt=0.0, x=0.0, y=0.0, tex=1, contrast=1.0, uv=3.0):
    return dict(z=z, half=half, tilt=tilt, x=x, y=y, tex=tex, contrast=contrast, uv=uv)


def TILTED(**kw):
    """The tilted_plane example: 12x12 plane at z=6 tilted 50 degrees, depth 1.4..10.6."""
    return [rect(6.0, (6.0, 6.0), tilt=50.0, **kw)]


def SINGLE(z=5.0, **kw):
    """The single_plane example: a fronto-parallel plane filling the view at depth z."""
    return [rect(z, (0.8 * z, 0.8 * z), uv=2.0, **kw)]


def build(planes, *, focus, angle, scale=1.0, W=None, H=None, spp=None, near_clip=1e-2, far_clip=1e4,
          aperture="concentric"):
    """A dr_thinlens scene of textured rectangles under a directional light along the view axis.

    ``scale`` multiplies every length (geometry, clip planes; ``focus`` is given
    in unscaled units and scaled too): the image is invariant under it.
    """
    import mitsuba as mi
    import thinlens as tl
    T = mi.ScalarTransform4f
    W0, H0 = size()
    W, H = W or W0, H or H0
    S = float(scale)
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "dr_thinlens", "focus_dist": focus * S, "defocus_angle": angle, "fov": 40.0,
                    "near_clip": near_clip * S, "far_clip": far_clip * S, "aperture": aperture,
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": spp or fwd_spp()}},
         "light": {"type": "directional", "direction": [0, 0, 1], "irradiance": {"type": "rgb", "value": math.pi}}}
    for i, p in enumerate(planes):
        m = (T().translate([p["x"] * S, p["y"] * S, p["z"] * S]) @ T().rotate([1, 0, 0], p["tilt"])
             @ T().scale([p["half"][0] * S, p["half"][1] * S, 1.0]))
        d[f"plane{i}"] = {"type": "rectangle", "to_world": m,
                          "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
                              "type": "bitmap", "bitmap": texture(p["tex"], p["contrast"]), "raw": True,
                              "to_uv": mi.ScalarTransform3f().scale(p["uv"])}}}}
    return tl.load_scene(d)


# --------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------

def finite(what, x):
    import numpy as np
    x = np.asarray(x)
    bad = int(np.count_nonzero(~np.isfinite(x)))
    if bad:
        raise Wrong(f"{what}: {bad} non-finite values")
    return x


def builtin_render(scene, spp, seed, kind="thinlens"):
    import mitsuba as mi
    import numpy as np
    from thinlens.camera import builtin_twin
    return np.array(mi.render(builtin_twin(scene, kind), spp=spp, seed=seed), dtype=np.float64)


def rel_diff(a, b):
    import numpy as np
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(1e-6, float(np.abs(b).max())))


def forward(scene, *, f=None, a=None, spp=None, seed=1, edges=True):
    """render() and jacobian() at the lens; both must be finite. Returns (img, img_j, jac)."""
    import thinlens as tl
    if f is None:
        f, a = tl.get_lens(scene)
    spp = spp or fwd_spp()
    img = finite("image", tl.render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed))
    img_j, jac = tl.jacobian(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, edges=edges)
    finite("jacobian image", img_j)
    finite("jacobian", jac)
    if rel_diff(img_j, img) > 1e-4:
        raise Wrong(f"jacobian()'s image differs from render()'s for the same seed (rel {rel_diff(img_j, img):.2g})")
    return img, img_j, jac


def vs_builtin(scene, img, spp, seed, tol, kind="thinlens", lens=None):
    """Same-seed comparison with Mitsuba's C++ camera at ``lens`` (default: the scene's); rel max error <= tol."""
    import thinlens as tl
    if lens is not None:
        tl.set_lens(scene, focus_dist=lens[0], defocus_angle=lens[1])
    ref = finite("builtin image", builtin_render(scene, spp, seed, kind))
    e = rel_diff(img, ref)
    if e > tol:
        raise Wrong(f"differs from Mitsuba's {kind} at the same seed: rel max {e:.3g} > {tol:g}")
    return e


def builtin_tol(f, a):
    """dr_thinlens vs the C++ thinlens, same seed: float32 rounding of the lens point grows with
    radius/focus (measured rel max 4e-6 at 30 deg, 2e-5 at 170, 1.2e-3 at 179.9: ~1e-6 * r/f)."""
    return 2e-5 + 4e-6 * math.tan(math.radians(a) / 2)


def expect_value_error(fn, name):
    """fn() must raise ValueError whose message names ``name``."""
    try:
        fn()
    except ValueError as e:
        if name not in str(e):
            raise Wrong(f"ValueError does not name {name!r}: {e}")
        return str(e)
    except Exception as e:  # noqa: BLE001
        raise Wrong(f"expected ValueError naming {name!r}, got {type(e).__name__}: {e}")
    raise Wrong(f"expected ValueError naming {name!r}, nothing was raised")


def target_of(scene, spp=None, seed=12345):
    """A 'photo': Mitsuba's own thinlens at the scene's lens, independent seed."""
    return builtin_render(scene, spp or target_spp(), seed)


def do_fit(scene, target, truth, *, init="near", spp=None, edges=False, seed=0, **kw):
    import thinlens as tl
    f, a = truth
    if init == "near":
        init = (f * 1.15, a * 0.85)
    r = tl.fit(scene, target, init=init, spp=spp or fit_spp(), progress=False, edges=edges, seed=seed, **kw)
    return r


def fit_numbers(r, allow_inf_se=False):
    vals = [r.focus_dist, r.defocus_angle]
    finite("estimate", vals)
    se = [r.focus_dist_stderr, r.defocus_angle_stderr]
    import numpy as np
    if np.any(np.isnan(se)):
        raise Wrong(f"stderr is NaN: {se}")
    if not allow_inf_se and not np.all(np.isfinite(se)):
        raise Wrong(f"stderr is infinite although the case is identifiable: {se}")
    return vals, se


def fit_summary(r):
    w = "; ".join(r.warnings) if r.warnings else "no warnings"
    return (f"f={r.focus_dist:.5g}±{r.focus_dist_stderr:.2g} a={r.defocus_angle:.5g}±{r.defocus_angle_stderr:.2g} "
            f"converged={r.converged} [{w}]")


def judge_fit(r, truth, *, flag_words=("poorly determined", "not identifiable", "ambiguous", "only the combination"),
              clean=False, allowed=()):
    """An identifiable fit: finite, converged, and each error within K_SIGMA stderr unless a warning flags it.
    ``clean``: a case whose lens the image determines well: no warning at all (except ``allowed`` ones).

    Returns (actual, error) where error is the largest |est - truth| / stderr.
    """
    vals, se = fit_numbers(r)
    if clean:
        # "precision:" says the goal was not reached within max_spp: a cost, not a flag on the answer
        extra = [w for w in r.warnings if not any(a in w for a in allowed) and not w.startswith("precision:")]
        if extra or not r.converged:
            raise Wrong(f"an identifiable case came back flagged or not converged: {fit_summary(r)}")
    z = [abs(v - t) / s if s > 0 else math.inf for v, t, s in zip(vals, truth, se)]
    # a warning flags the parameters it names ("focus_dist and defocus_angle: ... only the combination
    # ... is determined" names both)
    flagged = [n for n in ("focus_dist", "defocus_angle")
               if any(n in w and any(k in w for k in flag_words) for w in r.warnings)]
    if not r.converged:
        flagged.append("not converged")
    for n, zi in zip(("focus_dist", "defocus_angle"), z):
        if zi > K_SIGMA and n not in flagged and "not converged" not in flagged:
            raise Wrong(f"wrong answer not flagged: {n} is {zi:.1f} stderr from the truth; {fit_summary(r)}")
    return fit_summary(r), max(z)


# --------------------------------------------------------------------------
# Defocus angle
# --------------------------------------------------------------------------

F0 = 4.0  # the tilted plane's focus in most cases: inside its depth range 1.4..10.6


def _small_angle_case(a):
    import numpy as np
    sc = build(TILTED(), focus=F0, angle=a)
    img, _, jac = forward(sc)
    pin, _, _ = forward(sc, f=F0, a=0.0)
    W, H = size()
    pix = 2 * math.tan(math.radians(20)) / W
    blur_px = math.tan(math.radians(a) / 2) * abs(1 - F0 / 1.4) / pix  # largest circle of confusion, px
    # a sub-pixel shift s (px) changes a pixel by at most s * its largest neighbour difference
    grad = max(np.abs(np.diff(pin, axis=0)).max(), np.abs(np.diff(pin, axis=1)).max())
    bound = 2.0 * blur_px * grad + 1e-5
    d = float(np.abs(img - pin).max())
    if d > bound:
        raise Wrong(f"image moved {d:.3g} from the pinhole's, more than a {blur_px:.2g}-px blur allows ({bound:.3g})")
    e = vs_builtin(sc, img, fwd_spp(), 1, builtin_tol(F0, a), lens=(F0, a))
    return (f"finite; |I - I_pinhole| = {d:.2g} <= {bound:.2g} (blur {blur_px:.2g} px); vs built-in {e:.1e}; "
            f"max|dI/df| {np.abs(jac[..., 0]).max():.2g}", d)


@case("angle_0", "tilted plane, f=4, a=0 (exact pinhole)",
      "finite; |dI/df| <= 1e-6 (rounding); equals Mitsuba perspective at the same seed", group="angle")
def _():
    import numpy as np
    sc = build(TILTED(), focus=F0, angle=0.0)
    img, _, jac = forward(sc)
    # d/df of normalize(near_p * f / near_p.z) is 0 up to float rounding (measured 5e-8)
    if np.abs(jac[..., 0]).max() > 1e-6:
        raise Wrong(f"a pinhole image depends on focus_dist: max|dI/df| = {np.abs(jac[..., 0]).max():.3g}")
    e = vs_builtin(sc, img, fwd_spp(), 1, 1e-5, kind="perspective")
    return (f"finite; max|dI/df| {np.abs(jac[..., 0]).max():.1e}; vs perspective {e:.1e}; "
            f"max|dI/da| {np.abs(jac[..., 1]).max():.2g}", e)


for _a in (1e-6, 1e-3, 0.02):
    case(f"angle_{_a:g}", f"tilted plane, f=4, a={_a:g} deg (blur << 1 px)",
         "finite; image within the blur's bound of the pinhole image; equals built-in thinlens",
         group="angle")((lambda a: lambda: _small_angle_case(a))(_a))


def _large_angle_case(a):
    import numpy as np
    sc = build(TILTED(), focus=F0, angle=a)
    img, _, jac = forward(sc)
    e = vs_builtin(sc, img, fwd_spp(), 1, builtin_tol(F0, a))
    r = F0 * math.tan(math.radians(a) / 2)
    return f"finite; lens radius {r:.4g}; vs built-in {e:.1e}; max|J| {np.abs(jac).max():.2g}", e


for _a in (30.0, 90.0, 170.0, 179.9):
    case(f"angle_{_a:g}", f"tilted plane, f=4, a={_a:g} deg", "finite image and Jacobian; equals built-in thinlens",
         group="angle")((lambda a: lambda: _large_angle_case(a))(_a))


def _refusals(param, values):
    import numpy as np
    import thinlens as tl
    from thinlens.bridge import lens_image
    sc = build(TILTED(), focus=F0, angle=2.0)
    tgt = np.random.default_rng(0).random(size()[::-1] + (3,))
    ok = 0
    for v in values:
        lens = dict(focus_dist=F0, defocus_angle=2.0)
        lens[param] = v
        init = (lens["focus_dist"], lens["defocus_angle"])
        expect_value_error(lambda: tl.load_scene(sc, **lens), param)
        expect_value_error(lambda: tl.set_lens(sc, **{param: v}), param)
        expect_value_error(lambda: tl.render(sc, **lens), param)
        expect_value_error(lambda: tl.jacobian(sc, **lens), param)
        expect_value_error(lambda: tl.fit(sc, tgt, init=init, progress=False), param)
        expect_value_error(lambda: tl.defocus_radius(*init), param)
        # the JAX bridge never raises inside a callback: NaN so that a solver backs off
        out = np.asarray(lens_image(sc, spp=1)(np.array(init, dtype=np.float64)))
        if not np.all(np.isnan(out)):
            raise Wrong(f"lens_image at {param}={v!r} did not return NaN")
        ok += 7
        if tl.get_lens(sc) != (F0, 2.0):
            raise Wrong(f"a refused {param}={v!r} changed the scene's lens to {tl.get_lens(sc)}")
    return f"ValueError naming {param} from load_scene/set_lens/render/jacobian/fit/defocus_radius; bridge NaN ({ok} checks)", 0.0


@case("angle_refused", "a in {180, 180.5, -1, -1e-9, nan, inf}",
      "ValueError naming defocus_angle in every API; lens unchanged", group="angle")
def _():
    return _refusals("defocus_angle", [180.0, 180.5, -1.0, -1e-9, float("nan"), float("inf")])


# --------------------------------------------------------------------------
# Focus distance
# --------------------------------------------------------------------------

def _scaled_case(f_world, a=4.0):
    """The tilted plane scaled so that focus is f_world: the image must not change (float32 relative rounding)."""
    import numpy as np
    S = f_world / F0
    ref = build(TILTED(), focus=F0, angle=a)
    sc = build(TILTED(), focus=F0, angle=a, scale=S)
    img0, _, jac0 = forward(ref)
    img, _, jac = forward(sc)
    e = rel_diff(img, img0)
    if e > 1e-3:
        raise Wrong(f"image at scale {S:g} differs from scale 1 by rel {e:.3g}")
    # dI/df scales as 1/S (per world unit); dI/da is scale-free. Compared in RMS: a bilinear texture's
    # derivative jumps at texel boundaries, and rounding at another scale moves a few samples across
    # one (measured: rel RMS 0.3-0.5%, single pixels up to 4% at 4 spp).
    def rms_rel(x, y):
        return float(np.sqrt(np.mean((x - y) ** 2) / np.mean(y ** 2)))
    ej = rms_rel(jac[..., 0] * S, jac0[..., 0])
    ea = rms_rel(jac[..., 1], jac0[..., 1])
    if max(ej, ea) > 2e-2:
        raise Wrong(f"Jacobian at scale {S:g} is not the scaled one: rel RMS {ej:.3g} (df), {ea:.3g} (da)")
    return f"finite; image = scale-1 image to {e:.1e}; S*dI/df to {ej:.1e}, dI/da to {ea:.1e} (rel RMS)", e


for _f in (1e-4, 1e4, 1e7):
    case(f"focus_{_f:g}_scaled", f"tilted plane scaled x{_f / F0:g} so that f={_f:g} (near/far clip scaled), a=4",
         "finite; same image and scaled Jacobian as at scale 1", group="focus")(
        (lambda f: lambda: _scaled_case(f))(_f))


@case("focus_below_near_clip", "tilted plane, f=0.005 < near_clip=0.01, a=10",
      "finite; equals built-in thinlens", group="focus")
def _():
    import thinlens as tl
    sc = build(TILTED(), focus=0.005, angle=10.0)
    img, _, _ = forward(sc)
    e = vs_builtin(sc, img, fwd_spp(), 1, builtin_tol(*tl.get_lens(sc)))
    return f"finite; vs built-in {e:.1e}", e


def _far_focus_case(f, a):
    """Focus far behind the scene, lens radius of order 1: the image must approach focus at infinity."""
    import numpy as np
    import thinlens as tl
    sc = build(TILTED(), focus=f, angle=a)
    img, _, jac = forward(sc)
    e = vs_builtin(sc, img, fwd_spp(), 1, builtin_tol(*tl.get_lens(sc)))
    # the same lens radius with focus 10 x nearer than f: rays differ by radius*(1/f' - 1/f) in angle
    r = f * math.tan(math.radians(a) / 2)
    f2 = f / 10
    img2, _, _ = forward(sc, f=f2, a=math.degrees(2 * math.atan(r / f2)))
    d = rel_diff(img, img2)
    W, _ = size()
    pix = 2 * math.tan(math.radians(20)) / W
    shift_px = r * (1 / f2 - 1 / f) / pix
    grad = max(np.abs(np.diff(img2, axis=0)).max(), np.abs(np.diff(img2, axis=1)).max()) / np.abs(img2).max()
    bound = 2 * shift_px * grad + 1e-4
    if d > bound:
        raise Wrong(f"focus {f:g} vs {f2:g} at the same lens radius: rel {d:.3g} > {bound:.3g}")
    return f"finite; radius {r:.3g}; vs built-in {e:.1e}; vs focus {f2:g} same radius {d:.1e} <= {bound:.1e}", e


case("focus_1e4", "tilted plane (depth 1.4..10.6), f=1e4, a=0.01 (radius 0.87)",
     "finite; equals built-in; image as focus at 1e3 with the same radius (within the 0.04-px shift)",
     group="focus")(lambda: _far_focus_case(1e4, 0.01))
case("focus_1e7", "tilted plane, f=1e7, a=1e-5 (radius 0.87; focal points ~1e7 from the camera in float32)",
     "finite; equals built-in; image as focus at 1e6 with the same radius", group="focus")(
    lambda: _far_focus_case(1e7, 1e-5))
case("focus_1e7_wide", "tilted plane, f=1e7, a=30 (ray origins up to 2.7e6 from the camera)",
     "finite image and Jacobian; black (no ray reaches the plane); equals built-in", group="focus")(
    lambda: _wide_far())


def _wide_far():
    import numpy as np
    import thinlens as tl
    sc = build(TILTED(), focus=1e7, angle=30.0)
    img, _, jac = forward(sc)
    e = vs_builtin(sc, img, fwd_spp(), 1, builtin_tol(*tl.get_lens(sc)))
    # the 12x12 plane covers ~1e-11 of the 2.7e6-radius lens: (almost) no ray hits it
    m = float(np.abs(img).max())
    if m > 1e-3:
        raise Wrong(f"image should be ~black (no ray from a 2.7e6-radius lens reaches the plane), max {m:.3g}")
    return f"finite; black as it must be (max {m:.1e}); vs built-in {e:.1e}; max|J| {np.abs(jac).max():.2g}", e


@case("focus_refused", "f in {0, -0.0, -1, nan, inf, -inf}",
      "ValueError naming focus_dist in every API; lens unchanged", group="focus")
def _():
    return _refusals("focus_dist", [0.0, -0.0, -1.0, float("nan"), float("inf"), -float("inf")])


# --------------------------------------------------------------------------
# Focal plane position
# --------------------------------------------------------------------------

@case("on_focal_plane", "fronto-parallel plane at z=5, f=5 exactly (the kink of |1 - f/z|), a=4",
      "finite; image = pinhole image to float rounding; dI/da = 0 (zero blur at every angle); dI/df finite",
      group="focal plane")
def _():
    import numpy as np
    sc = build(SINGLE(5.0), focus=5.0, angle=4.0)
    img, _, jac = forward(sc, edges=False)
    pin, _, _ = forward(sc, f=5.0, a=0.0, edges=False)
    d = rel_diff(img, pin)
    if d > 1e-4:
        raise Wrong(f"in-focus plane differs from the pinhole image by rel {d:.3g}")
    ja = float(np.abs(jac[..., 1]).max())
    jf = float(np.abs(jac[..., 0]).max())
    # off the plane the angle derivative is O(|dI/dx| * tan' * |1 - f/z|); on it only rounding remains
    sc2 = build(SINGLE(5.0), focus=4.0, angle=4.0)
    _, _, jac2 = forward(sc2, edges=False)
    ja2 = float(np.abs(jac2[..., 1]).max())
    if ja > 1e-3 * ja2:
        raise Wrong(f"dI/da on the focal plane is {ja:.3g}, not ~0 (off it: {ja2:.3g})")
    for eps in (1e-7, -1e-7):  # either side of the kink
        forward(sc, f=5.0 * (1 + eps), a=4.0, edges=False)
    return f"finite; vs pinhole {d:.1e}; max|dI/da| {ja:.1e} (off-plane {ja2:.2g}); max|dI/df| {jf:.2g}", d


def _fit_focus_case(f, a, clean=False):
    sc = build(TILTED(), focus=f, angle=a)
    forward(sc)
    tgt = target_of(sc)
    r = do_fit(sc, tgt, (f, a))
    return judge_fit(r, (f, a), clean=clean)


case("focus_behind_all", "tilted plane (depth 1.4..10.6), f=20, a=2: fit from init (1.15 f, 0.85 a)",
     f"finite forward; fit within {K_SIGMA:g} stderr or flagged", quick=False, group="focal plane", budget=(90, 240))(
    lambda: _fit_focus_case(20.0, 2.0))
case("focus_in_front_of_all", "tilted plane (depth 1.4..10.6), f=1, a=4: fit from init",
     f"finite forward; fit within {K_SIGMA:g} stderr or flagged", quick=False, group="focal plane", budget=(90, 240))(
    lambda: _fit_focus_case(1.0, 4.0))
case("focus_inside", "tilted plane, f=4, a=6: fit from init (the reference fit)",
     f"fit within {K_SIGMA:g} stderr, no warnings", group="focal plane", budget=(90, 240))(
    lambda: _fit_focus_case(4.0, 6.0, clean=True))


# --------------------------------------------------------------------------
# Identifiability
# --------------------------------------------------------------------------

@case("single_plane", "fronto-parallel plane z=5, f=3, a=8: fit from init (4, 5)",
      "warning: only tan(a/2)*|1-f/z| determined; that blur recovered within 4 of its own stderr "
      "(1-parameter sandwich at the estimate)", group="identifiability", budget=(120, 300))
def _():
    import numpy as np
    import thinlens as tl
    f, a, z = 3.0, 8.0, 5.0
    sc = build(SINGLE(z), focus=f, angle=a)
    tgt = target_of(sc)
    r = do_fit(sc, tgt, (f, a), init=(4.0, 5.0))
    vals, se = fit_numbers(r, allow_inf_se=True)
    if not any("only the combination" in w or "not identifiable" in w for w in r.warnings):
        raise Wrong(f"the fit did not say that only the blur product is determined: {fit_summary(r)}")
    b = lambda f, a: math.tan(math.radians(a) / 2) * abs(1 - f / z)  # noqa: E731
    b_true, b_est = b(f, a), b(*vals)
    # stderr of the one thing the image determines: the image is a function of b alone, so
    # dI/db = (dI/da) / (db/da); cluster-robust sandwich from independent renders at the estimate
    fe, ae = vals
    _, jac = tl.jacobian(sc, focus_dist=fe, defocus_angle=ae, spp=fit_spp(), seed=77, edges=False)
    res = tl.render(sc, focus_dist=fe, defocus_angle=ae, spp=fit_spp(), seed=78).astype(np.float64) - tgt
    dbda = abs(1 - fe / z) * 0.5 / math.cos(math.radians(ae) / 2) ** 2 * math.pi / 180
    j = jac[..., 1].astype(np.float64) / dbda
    H, W = j.shape[:2]
    g = (j * res).sum(-1)[: H // 8 * 8, : W // 8 * 8].reshape(H // 8, 8, W // 8, 8).sum(axis=(1, 3))
    se_b = math.sqrt(float(np.sum(g ** 2))) / float(np.sum(j * j))
    zb = abs(b_est - b_true) / se_b
    if not (zb <= K_SIGMA):
        raise Wrong(f"blur {b_est:.5g} vs {b_true:.5g} is {zb:.1f} stderr ({se_b:.2g}) off; {fit_summary(r)}")
    return (f"flagged; blur {b_est:.5g} vs {b_true:.5g} ({zb:.1f} stderr of {se_b:.1g}); {fit_summary(r)}", zb)


@case("near_pinhole_fit", "tilted plane, f=4, a=0.02 (blur 0.04 px): fit from init (5, 0.5)",
      "warning: not identifiable / poorly determined; no NaN (infinite stderr allowed)", group="identifiability",
      budget=(120, 300))
def _():
    sc = build(TILTED(), focus=4.0, angle=0.02)
    tgt = target_of(sc)
    r = do_fit(sc, tgt, (4.0, 0.02), init=(5.0, 0.5))
    vals, se = fit_numbers(r, allow_inf_se=True)
    if not any("not identifiable" in w or "poorly determined" in w for w in r.warnings):
        raise Wrong(f"a near-pinhole fit gave no identifiability warning: {fit_summary(r)}")
    return f"flagged; {fit_summary(r)}", float("nan")


def _two_planes(occlusion):
    """Near plane z=3, far plane z=8. occlusion: the near plane covers the left half of the far one;
    else side by side with a gap of empty background (no sign information anywhere)."""
    if occlusion:
        return [rect(8.0, (4.0, 3.0), tex=3), rect(3.0, (0.8, 1.2), x=-0.8, tex=2)]
    return [rect(8.0, (1.3, 2.4), x=1.95, tex=3), rect(3.0, (0.46, 0.9), x=-0.72, tex=2)]


TWIN_TRUTH = (3.6, 6.4)  # focus between the depths; its twin: focus in front of the nearer (~2.2, ~4.8)


def _twin_case(occlusion):
    f, a = TWIN_TRUTH
    sc = build(_two_planes(occlusion), focus=f, angle=a)
    forward(sc)
    tgt = target_of(sc)
    r = do_fit(sc, tgt, (f, a), init=None, edges=True)
    vals, se = fit_numbers(r, allow_inf_se=True)
    u1, u2, w = 1 / 3, 1 / 8, 1 / f
    T = f * math.tan(math.radians(a) / 2)
    T2 = T * ((w - u2) - (u1 - w)) / (u1 - u2)
    w2 = u1 + T * (u1 - w) / T2
    twin = (1 / w2, math.degrees(2 * math.atan(T2 * w2)))  # radius T2 = f2 tan(a2/2)
    near_truth = abs(vals[0] - f) / f < 0.1
    near_twin = abs(vals[0] - twin[0]) / twin[0] < 0.1
    amb = any("ambiguous" in x for x in r.warnings)
    desc = f"twin at f={twin[0]:.3g}, a={twin[1]:.3g}; {fit_summary(r)}"
    if occlusion:
        if not near_truth:
            raise Wrong(f"occlusion decides, but the fit chose f={vals[0]:.4g}: {desc}")
        judge_fit(r, (f, a))
    else:
        if not (near_truth or near_twin):
            raise Wrong(f"neither the truth nor its twin: {desc}")
        if not amb:
            raise Wrong(f"nothing decides between truth and twin, but no ambiguity was reported: {desc}")
    return desc, abs(vals[0] - f) / f


case("twin_occlusion", "near plane z=3 partly covering a far plane z=8; f=3.6, a=6.4; blind fit",
     "the truth, not the twin in front of z=3 (occlusion decides)", quick=False,
     group="identifiability", budget=(300, 600))(lambda: _twin_case(True))
case("twin_no_occlusion", "planes z=3 and z=8 side by side, no overlap; f=3.6, a=6.4; blind fit",
     "truth or twin, with an 'ambiguous' warning (nothing decides)", quick=False,
     group="identifiability", budget=(300, 600))(lambda: _twin_case(False))


# --------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------

def _target_case(kind):
    import numpy as np
    f, a = 4.0, 6.0
    planes = TILTED(contrast=0.05) if kind == "low_contrast" else TILTED()
    sc = build(planes, focus=f, angle=a)
    tgt = target_of(sc, spp=16 if kind == "noisy" else None)
    rng = np.random.default_rng(7)
    if kind == "low_contrast":  # a camera's read noise does not shrink with the contrast
        tgt = tgt + rng.normal(0.0, 0.002, tgt.shape)
    H, W = tgt.shape[:2]
    idx = rng.choice(H * W, 6, replace=False)
    if kind == "hot":
        tgt.reshape(-1, 3)[idx] = 1e3
    if kind == "nan":
        tgt.reshape(-1, 3)[idx] = np.nan
        tgt.reshape(-1, 3)[idx[:2]] = np.inf
    r = do_fit(sc, tgt, (f, a))
    if kind == "nan" and not any("NaN/Inf pixels masked" in w for w in r.warnings):
        raise Wrong(f"NaN target pixels were not reported: {fit_summary(r)}")
    if kind in ("noisy", "nan", "hot"):  # still identifiable: no other warning
        return judge_fit(r, (f, a), clean=True, allowed=("masked out",))  # "... pixels masked out"
    # hot pixels: an L2 fit follows them anywhere, so they must be found and masked (or do no harm);
    # judge_fit refuses the infinite stderr this case must not have
    return judge_fit(r, (f, a))


case("target_noisy_16spp", "tilted plane f=4 a=6, target at 16 spp",
     f"within {K_SIGMA:g} stderr (target noise in the stderr), no warning",
     group="targets", budget=(90, 240))(lambda: _target_case("noisy"))
case("target_hot_pixels", "tilted plane f=4 a=6, 6 pixels at 1e3",
     f"hot pixels masked with a warning (the blur is identifiable): within {K_SIGMA:g} stderr, finite stderr",
     group="targets", budget=(90, 240))(lambda: _target_case("hot"))
case("target_nan_pixels", "tilted plane f=4 a=6, 4 NaN + 2 Inf pixels",
     f"masked with a warning, no other; within {K_SIGMA:g} stderr",
     group="targets", budget=(90, 240))(lambda: _target_case("nan"))
case("target_low_contrast", "tilted plane f=4 a=6, texture contrast x0.05, read noise sigma 0.002", f"within {K_SIGMA:g} stderr, or flagged",
     quick=False, group="targets", budget=(90, 240))(lambda: _target_case("low_contrast"))


@case("target_constant", "constant target (0.5) and an all-NaN target", "ValueError naming target", group="targets")
def _():
    import numpy as np
    import thinlens as tl
    sc = build(TILTED(), focus=4.0, angle=6.0)
    W, H = size()
    m1 = expect_value_error(lambda: tl.fit(sc, np.full((H, W, 3), 0.5), init=(4.0, 6.0), progress=False), "target")
    m2 = expect_value_error(lambda: tl.fit(sc, np.full((H, W, 3), np.nan), init=(4.0, 6.0), progress=False), "target")
    return f"ValueError: {m1} / {m2}", 0.0


# --------------------------------------------------------------------------
# Scale and precision
# --------------------------------------------------------------------------

def _scale_fit(S, f, a, planes, init="near"):
    sc = build(planes, focus=f, angle=a, scale=S)
    tgt = target_of(sc)
    truth = (f * S, a)
    r = do_fit(sc, tgt, truth, init=init)
    rel = [abs(r.focus_dist - truth[0]) / truth[0], abs(r.defocus_angle - a) / a]
    rse = [r.focus_dist_stderr / truth[0], r.defocus_angle_stderr / a]
    return r, truth, rel, rse


def _scale_fit_case(S, f, a, planes, *, reference=False, expect_flag=None, clean=False, init="near"):
    """A fit at scale S; ``reference``: also at scale 1, and relative errors/stderrs must agree
    (the images agree to float32 rounding, so the fits must too: within 20% and 0.2 stderr).
    ``expect_flag``: the parameter the fit must call poorly determined."""
    r, truth, rel, rse = _scale_fit(S, f, a, planes, init=init)
    actual, z = judge_fit(r, truth, clean=clean)
    txt = f"rel err {rel[0]:.2g}/{rel[1]:.2g}, rel stderr {rse[0]:.2g}/{rse[1]:.2g}"
    if expect_flag and not any(expect_flag in w and "determined" in w for w in r.warnings):
        raise Wrong(f"{expect_flag} should be flagged as poorly determined: {actual}")
    if reference:
        _, _, rel1, rse1 = _scale_fit(1.0, f, a, planes)
        for k in range(2):
            if not (abs(rse[k] / rse1[k] - 1) <= 0.2 and abs(rel[k] - rel1[k]) <= 0.2 * rse1[k]):
                raise Wrong(f"scale {S:g} fit differs from scale 1: {txt} vs rel err {rel1[0]:.2g}/{rel1[1]:.2g}, "
                            f"rel stderr {rse1[0]:.2g}/{rse1[1]:.2g}")
        txt += f" (scale 1: {rel1[0]:.2g}/{rel1[1]:.2g}, {rse1[0]:.2g}/{rse1[1]:.2g})"
    return f"{txt}; {actual}", max(rel)


for _S in (0.0025, 2500.0):
    case(f"scale_fit_f{F0 * _S:g}", f"tilted plane scaled x{_S:g}: f={F0 * _S:g}, a=6; fit from init, and at scale 1",
         "relative error and stderr as at scale 1 (within 20%, 0.2 stderr); within 4 stderr",
         quick=(_S == 2500.0), group="scale", budget=(120, 300))(
        (lambda S: lambda: _scale_fit_case(S, F0, 6.0, TILTED(), reference=True, clean=True))(_S))

# a plane filling the view, depth +-13% around f: the blur runs from 0 to ~5 px even at a = 60; it is
# 60x60 so that no ray from the 3.5-radius lens sees past its edges (the fits here leave the edge term out)
NARROW = [rect(6.0, (30.0, 30.0), tilt=29.0, uv=15.0)]
# Stiff: with |1 - f/z| <= 0.13 the blur is 8x more sensitive to f than on TILTED (the loss grows 400x at
# f +- 5%), so the basin is narrow: from (1.15 f, 0.85 a) the local fit ends elsewhere (flagged); start at 2%/10%.
case("scale_fit_a60", "plane filling the view, depth 5.3..6.9, f=6, a=60 (blur 0..5 px); fit from (1.02 f, 0.9 a)",
     f"within {K_SIGMA:g} stderr, no warning", quick=False, group="scale", budget=(90, 240))(
    lambda: _scale_fit_case(1.0, 6.0, 60.0, NARROW, clean=True, init=(6.12, 54.0)))
case("blind_a60", "as scale_fit_a60, blind start (no init)",
     "the truth, no warning (the blur is identifiable; the blind grid must reach a = 60)", quick=False,
     group="scale", budget=(120, 300))(
    lambda: _scale_fit_case(1.0, 6.0, 60.0, NARROW, clean=True, init=None))
case("scale_fit_a2", "tilted plane, f=4, a=2 (blur up to ~2 px at 48 px: near the smallest identifiable angle)",
     f"within {K_SIGMA:g} stderr, no warning", quick=False, group="scale", budget=(90, 240))(
    lambda: _scale_fit_case(1.0, 4.0, 2.0, TILTED(), clean=True))
case("scale_fit_a0.05", "tilted plane, f=200 (50x behind it), a=0.05 (blur ~1 px): blur ~ radius/z, f free",
     "focus_dist flagged as poorly determined; within 4 stderr", quick=False, group="scale", budget=(90, 240))(
    lambda: _scale_fit_case(1.0, 200.0, 0.05, TILTED(), expect_flag="focus_dist"))


@case("float64_bridge", "JAX float64 params [4e4, 6] over the float32 renderer (scene x1e4)",
      "float64 params accepted; f32 image; JVP = J t exactly; a 1e-9 relative change of f gives a finite, tiny change",
      group="scale")
def _():
    import jax
    import jax.numpy as jnp
    import numpy as np
    import thinlens as tl
    from thinlens.bridge import lens_image
    sc = build(TILTED(), focus=F0, angle=6.0, scale=1e4)
    fn = lens_image(sc, spp=fwd_spp(), seed=3, edges=False)
    p = jnp.array([F0 * 1e4, 6.0], dtype=jnp.float64)
    t = jnp.array([1.0, 0.5], dtype=jnp.float64)
    y, dy = jax.jvp(fn, (p,), (t,))
    finite("bridge image", y)
    finite("bridge tangent", dy)
    if p.dtype != jnp.float64 or y.dtype != jnp.float32:
        raise Wrong(f"dtypes: params {p.dtype}, image {y.dtype}")
    _, jac = tl.jacobian(sc, focus_dist=F0 * 1e4, defocus_angle=6.0, spp=fwd_spp(), seed=3, edges=False)
    ref = np.einsum("hwck,k->hwc", jac.astype(np.float64), np.asarray(t)).astype(np.float32)
    e = rel_diff(np.asarray(dy), ref)
    if e > 1e-6:
        raise Wrong(f"JVP differs from J t by rel {e:.3g}")
    y2 = fn(p * jnp.array([1 + 1e-9, 1.0]))
    d = float(np.abs(np.asarray(y2) - np.asarray(y)).max())
    finite("bridge image (perturbed)", y2)
    if d > 1e-3:
        raise Wrong(f"a 1e-9 relative change of focus_dist changed the image by {d:.3g}")
    g = jax.grad(lambda q: jnp.sum(fn(q).astype(jnp.float64) ** 2))(p)
    finite("bridge gradient", g)
    return f"f64 in, f32 out; JVP vs J t {e:.1e}; 1e-9 perturbation {d:.1e}; grad finite", e


# --------------------------------------------------------------------------
# Determinism and the spp ladder
# --------------------------------------------------------------------------

@case("determinism", "tilted plane f=4 a=6: render, jacobian (edges on), fit (seed 5) twice",
      "bit-identical images, Jacobians and fit results", group="determinism", budget=(90, 300))
def _():
    import numpy as np
    import thinlens as tl
    sc = build(TILTED(), focus=4.0, angle=6.0)
    a1, b1 = tl.render(sc, spp=fwd_spp(), seed=5), tl.jacobian(sc, focus_dist=4.0, defocus_angle=6.0, spp=fwd_spp(), seed=5)
    a2, b2 = tl.render(sc, spp=fwd_spp(), seed=5), tl.jacobian(sc, focus_dist=4.0, defocus_angle=6.0, spp=fwd_spp(), seed=5)
    if not (np.array_equal(a1, a2) and np.array_equal(b1[0], b2[0]) and np.array_equal(b1[1], b2[1])):
        raise Wrong("render or jacobian differs between two runs with the same seed")
    a3 = tl.render(sc, spp=fwd_spp(), seed=6)
    if np.array_equal(a1, a3):
        raise Wrong("a different seed gives the same image (the seed is ignored)")
    tgt = target_of(sc)
    kw = dict(init=(4.6, 5.1), spp=8, progress=False, edges=False, seed=5, max_steps=4 if CFG["quick"] else 40)
    r1, r2 = tl.fit(sc, tgt, **kw), tl.fit(sc, tgt, **kw)
    d1, d2 = r1.to_dict(), r2.to_dict()
    for d in (d1, d2):
        d.pop("wall_time_s")
        for h in d["history"]:
            h.pop("wall_time")
        for st in d["stages"]:
            st.pop("seconds")
    if d1 != d2:
        diff = [k for k in d1 if d1[k] != d2[k]]
        raise Wrong(f"two fits with seed 5 differ in {diff}")
    return f"bit-identical (fit: {len(d1['history'])} history entries, f={r1.focus_dist!r})", 0.0


@case("spp_ladder", "tilted plane f=4 a=6, target 256 spp; fits at 4, 16, 64, 256 spp from init",
      "from 16 spp on, stderr follows sqrt(1/spp + 1/256) (1/sqrt(spp) down to the target's floor) within the "
      "stderr's own sampling error (3 sd of a ratio of two, x1.84); "
      "at 4 spp it is no better than that law; every fit within 4 stderr", quick=False,
      group="determinism", budget=(300, 900))
def _():
    sc = build(TILTED(), focus=4.0, angle=6.0)
    tgt = target_of(sc, spp=256)
    rows = []
    for spp in (4, 16, 64, 256):
        r = do_fit(sc, tgt, (4.0, 6.0), spp=spp, precision=0)  # the law is for a fixed spp: no precision goal
        judge_fit(r, (4.0, 6.0))
        rows.append((spp, r.focus_dist_stderr, r.defocus_angle_stderr,
                     abs(r.focus_dist - 4.0), abs(r.defocus_angle - 6.0)))
    law = lambda spp: math.sqrt(1 / spp + 1 / 256)  # noqa: E731  (render noise + the target's own)
    ref = rows[1]  # 16 spp
    worst = 1.0
    txt = ", ".join(f"spp {s}: se_f {sf:.2g} (err {ef:.2g}), se_a {sa:.2g} (err {ea:.2g})" for s, sf, sa, ef, ea in rows)
    for spp, sf, sa, ef, ea in rows[2:]:
        pred = law(spp) / law(16)
        for got in (sf / ref[1], sa / ref[2]):
            worst = max(worst, got / pred, pred / got)
    # the stderr comes from G cluster sums (8x8 pixels): its relative sampling error is ~1/sqrt(2G),
    # so the log of a ratio of two has sd ~1/sqrt(G); allow 3 of those (x1.84 at 48x32, G = 24)
    W, H = size()
    G = math.ceil(W / 8) * math.ceil(H / 8)
    tol = math.exp(3 / math.sqrt(G))
    if worst > tol:
        raise Wrong(f"stderr does not follow sqrt(1/spp + 1/256) from 16 spp on: worst ratio {worst:.2f} > {tol:.2f}; {txt}")
    low = rows[0]
    pred4 = law(4) / law(16)
    r4 = min(low[1] / ref[1], low[2] / ref[2]) / pred4
    if r4 < 1 / tol:
        raise Wrong(f"the 4-spp fit claims less uncertainty than its noise allows ({r4:.2f} x the law); {txt}")
    return f"law within x{worst:.2f} (tol x{tol:.2f}) from 16 spp; 4 spp at {r4:.1f} x the law; {txt}", worst


# --------------------------------------------------------------------------
# Worker and driver
# --------------------------------------------------------------------------

def run_one(c):
    t0 = time.perf_counter()
    try:
        actual, err = c.fn()
        status = "ok"
    except Wrong as e:
        actual, err, status = str(e), math.nan, "wrong"
    except Exception as e:  # noqa: BLE001
        tb = traceback.format_exc().strip().splitlines()
        actual, err, status = f"crash: {type(e).__name__}: {e} ({tb[-3].strip() if len(tb) > 2 else ''})", math.nan, "crash"
    return dict(case=c.name, status=status, actual=actual, error=err, seconds=time.perf_counter() - t0)


def worker(quick):
    CFG["quick"] = quick
    os.environ.setdefault("THINLENS_SKIP_PROBE", "1")
    import thinlens  # noqa: F401  (variant and registration before the first case)
    out = sys.stdout
    sys.stdout = sys.stderr  # anything else printed goes to stderr
    by_name = {c.name: c for c in CASES}
    for line in sys.stdin:
        name = line.strip()
        if not name:
            continue
        res = run_one(by_name[name])
        out.write("@@RESULT " + json.dumps(res) + "\n")
        out.flush()


class Worker:
    def __init__(self, quick):
        cmd = [sys.executable, __file__, "--worker"] + (["--quick"] if quick else [])
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def run(self, name, budget):
        self.p.stdin.write(name + "\n")
        self.p.stdin.flush()
        deadline = time.monotonic() + budget
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([self.p.stdout], [], [], left)
            if not r:
                return None
            line = self.p.stdout.readline()
            if not line:
                return dict(case=name, status="crash", actual="crash: the worker process died", error=math.nan)
            k = line.find("@@RESULT ")  # C++ log lines may leave colour codes before it
            if k >= 0:
                return json.loads(line[k + len("@@RESULT "):])

    def kill(self):
        try:
            self.p.kill()
            self.p.wait(timeout=10)
        except Exception:  # noqa: BLE001
            pass


def write_reports(rows, out: Path, quick: bool, total_s: float):
    out.mkdir(parents=True, exist_ok=True)
    fields = ["case", "group", "inputs", "expected", "actual", "error", "seconds", "budget_s", "status"]
    with open(out / "stability.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in fields})
    n_ok = sum(r["status"] == "ok" for r in rows)
    lines = [f"# Stability matrix ({'--quick' if quick else 'default'})", "",
             f"`python scripts/bench/stability.py --out DIR{' --quick' if quick else ''}`: "
             f"{n_ok}/{len(rows)} cases ok, {total_s:.0f} s in all.", "",
             "| case | inputs | expected | actual | error | s | status |", "|---|---|---|---|---|---|---|"]

    def cell(x):
        return str(x).replace("|", "\\|").replace("\n", " ")
    for r in rows:
        e = r.get("error")
        es = "" if e is None or (isinstance(e, float) and math.isnan(e)) else f"{e:.3g}"
        lines.append("| " + " | ".join(cell(v) for v in (r["case"], r["inputs"], r["expected"], r["actual"], es,
                                                         f"{r['seconds']:.1f}", r["status"])) + " |")
    (out / "stability.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", default="", help="comma-separated case names")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.quick)
    cases = [c for c in CASES if c.quick or not args.quick]
    if args.only:
        names = set(args.only.split(","))
        unknown = names - {c.name for c in CASES}
        if unknown:
            ap.error(f"unknown case(s): {', '.join(sorted(unknown))}")
        cases = [c for c in CASES if c.name in names]
    if args.list:
        for c in cases:
            print(f"{c.name:28s} {'quick ' if c.quick else 'full  '} {c.inputs}")
        return 0
    if args.out is None:
        ap.error("--out DIR is required")
    t0 = time.perf_counter()
    rows = []
    w = None
    for c in cases:
        if w is None:
            w = Worker(args.quick)
        budget = c.budget(args.quick)
        ts = time.perf_counter()
        res = w.run(c.name, budget)
        if res is None:
            w.kill()
            w = None
            res = dict(case=c.name, status="hang", actual=f"hang: still running after its {budget} s budget "
                       "(worker killed)", error=math.nan)
        elif res["status"] == "crash" and "worker process died" in res["actual"]:
            w.kill()
            w = None
        res["seconds"] = res.get("seconds", time.perf_counter() - ts)
        res.update(group=c.group, inputs=c.inputs, expected=c.expected, budget_s=budget)
        rows.append(res)
        print(f"{res['status']:6s} {c.name:28s} {res['seconds']:6.1f} s  {res['actual'][:160]}", flush=True)
        write_reports(rows, args.out, args.quick, time.perf_counter() - t0)
    if w is not None:
        w.p.stdin.close()
        w.kill()
    bad = [r for r in rows if r["status"] != "ok"]
    print(f"{len(rows) - len(bad)}/{len(rows)} ok; wrote {args.out / 'stability.csv'} and {args.out / 'stability.md'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
