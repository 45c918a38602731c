"""fit()'s input, checked before any rendering: the target against the film, the mask, hot and NaN pixels, init, spp."""
from __future__ import annotations

import warnings as warnings_module
from dataclasses import dataclass

import numpy as np

from ..camera import camera_dict, film_size, pixel_format, sensor_of, with_sensor
from ..sensor import check_defocus_angle, check_focus_dist
from .config import EXPOSURES, SOLVERS, FitConfig


def _rgb_scene(scene, target):
    """The scene and target with an RGB film where the scene's film stores RGBA (the target's alpha dropped too).

    The fit compares colour: the lens Jacobian's one-trace path and its edge term
    are RGB, and alpha carries no blur that the colour does not. Shapes, emitters,
    pose, sampler and pixel filter are the scene's; other pixel formats are refused.
    """
    film = sensor_of(scene).film()
    fmt = pixel_format(film).get("pixel_format", "rgb")  # {} for another film than hdrfilm: left as it is
    if fmt == "rgb":
        return scene, target
    if fmt != "rgba":
        raise ValueError(f"film: pixel_format {fmt!r}: fit() works on colour films (rgb or rgba)")
    (w, h), (cw, ch), (ox, oy) = film.size(), film.crop_size(), film.crop_offset()
    d = {"type": "hdrfilm", "width": int(w), "height": int(h), "rfilter": film.rfilter(), "pixel_format": "rgb",
         "sample_border": bool(film.sample_border())}
    if (cw, ch) != (w, h):
        d.update(crop_offset_x=int(ox), crop_offset_y=int(oy), crop_width=int(cw), crop_height=int(ch))
    t = np.asarray(target)
    return with_sensor(scene, camera_dict(scene, film=d)), (t[..., :3] if t.ndim == 3 and t.shape[-1] == 4 else t)


def _check_target(scene, target, mask, warnings):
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
        if weight.sum() < 16:
            raise ValueError(f"mask: selects {int(weight.sum())} pixels; the fit needs at least 16")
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


@dataclass
class _Problem:
    """What fit() was given, checked: the scene (RGB film), target and weight, spp, budget, warnings."""

    scene: object
    target: np.ndarray
    weight: np.ndarray
    init: tuple | None
    spp: int
    max_spp: int
    fit_gain: bool
    config: FitConfig
    warnings: list
    spp_given: bool = True  # False: spp is the scene's default (the final stage may start lower, first_spp)

    @classmethod
    def make(cls, scene, target, *, init, spp, max_spp, solver, mask, exposure, config):
        if solver not in SOLVERS:
            raise ValueError(f"solver: unknown value {solver!r}; expected one of {', '.join(SOLVERS)}")
        if exposure not in EXPOSURES:
            raise ValueError(f"exposure: unknown value {exposure!r}; expected one of {', '.join(EXPOSURES)}")
        sensor_of(scene)
        warnings: list[str] = []
        init = _check_init(init)
        scene, target = _rgb_scene(scene, target)
        target, weight = _check_target(scene, target, mask, warnings)
        spp_given = spp is not None
        if spp is None:
            spp = max(64, int(sensor_of(scene).sampler().sample_count()))
        if int(spp) != spp or int(spp) < 2:
            raise ValueError(f"spp must be an integer >= 2 (the corrected loss uses two renders), got {spp!r}")
        spp = int(spp)
        top = spp * int(config.max_spp_factor) if max_spp is None else max_spp
        if int(top) != top or int(top) < spp:
            raise ValueError(f"max_spp must be an integer >= spp ({spp}), got {max_spp!r}")
        return cls(scene, target, weight, init, spp, int(top), exposure == "fit", config, warnings, spp_given)
