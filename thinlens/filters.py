"""Pixel (reconstruction) filters by filter importance sampling: the target renderer's filter, rendered.

A film's pixel filter k weights each sample by where it lands: pixel p is
I_p = ∫ k(s - c_p) L(s) ds / ∫ k, with c_p the pixel's centre. Mitsuba's
``rfilter`` does this by *splatting*: every sample is added to all the
pixels within the filter's radius, with the weights normalised per pixel.
Blender Cycles (and this module) do it by *importance sampling* instead:
each sample's film position is its pixel's centre plus an offset drawn from
the filter's own distribution, separately in x and y, and it counts in its
own pixel alone, with weight 1 (times the kernel's sign and ∫|k| / ∫k for a
filter with negative lobes). In expectation the two are the same image;
but splatting correlates the noise of neighbouring pixels (and a Mitsuba
film whose filter is wider than a box has a sample border, so
:func:`thinlens.render.render_lenses` cannot use its mosaic), while
importance sampling keeps each pixel's samples its own: pixel noise stays
independent, the fit's cluster covariance honest, and the mosaic of lenses
works (the offset is applied in the image's pixel coordinates, tile by tile).

``dr_thinlens``'s ``pixel_filter`` parameter (a spec string) turns it on;
``"box"`` (the default) is the identity, today's uniform sample in the pixel.

.. list-table:: Filter specs
   :header-rows: 1

   * - Spec
     - Kernel k(x), x in pixels
     - Support (px)
     - As
   * - ``box`` / ``box:W``
     - 1 for |x| <= W/2 (W = 1: the identity)
     - W/2
     - Mitsuba ``box``; Cycles ``BOX`` of width W
   * - ``tent:R``
     - max(0, 1 - |x|/R), R = 1 by default
     - R
     - Mitsuba ``tent`` (``radius``)
   * - ``gaussian:S``
     - max(0, exp(-x²/2S²) - exp(-8)), S = 0.5 by default
     - 4 S
     - Mitsuba ``gaussian`` (``stddev``)
   * - ``blackman-harris:W``
     - 0.35875 - 0.48829 cos v + 0.14128 cos 2v - 0.01168 cos 3v,
       v = 2π (x / 2W + 1/2), W = 1.5 by default
     - W (the window spans 2W: Cycles doubles the width)
     - Cycles ``BLACKMAN_HARRIS`` with ``filter_width`` W (Blender's default, 1.5)
   * - ``blurred-box:S``
     - Φ((x + 1/2)/S) - Φ((x - 1/2)/S) (Φ the normal CDF): the box pixel blurred by a Gaussian of stddev S
     - 1/2 + 4 S
     - the fit's unknown-filter model (``target_filter="estimate"``): its variance is 1/12 + S²
   * - ``mitchell``, ``catmullrom``
     - Mitchell–Netravali with (B, C) = (1/3, 1/3), (0, 1/2)
     - 2
     - Mitsuba ``mitchell``, ``catmullrom`` (signed weights: negative lobes)
   * - ``lanczos:L``
     - sinc(x) sinc(x / L), L = 3 by default
     - L
     - Mitsuba ``lanczos`` (``lobes``; signed weights)

The offset is drawn from |k| by an inverse-CDF table of ``TABLE_SIZE`` + 1
values (linear interpolation between them, as Cycles' ``filter_table``), and
the sample weighted by sign(k(offset)) ∫|k| / ∫k per axis (1 for a
non-negative kernel, which then costs nothing). The sample's pixel is read
back from its float32 film position: one within float rounding (~1e-5 px) of
its pixel's border can be taken for the neighbour's, and lands on the far
side of the filter (probability ~1e-5 per sample; it is why a mosaic tile
and a single render differ in a handful of samples).

Known-filter route of the fit: :func:`thinlens.camera.with_target_filter` gives a scene whose
dr_thinlens renders the target renderer's filter.
"""
from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field

import numpy as np


#: Inverse-CDF table entries (uniform in the CDF) of a filter's 1D distribution: a tail bin holds 1.5e-5 of
#: the mass (at 4096 the Gaussian's last 0.25 px was one uniform bin, visible in a 4e5-draw histogram).
TABLE_SIZE = 1 << 16
#: Resolution of the fine grid (over the support) the table and the normalisations are computed on.
_FINE = 1 << 20

KINDS = ("box", "tent", "gaussian", "blackman-harris", "blurred-box", "mitchell", "catmullrom", "lanczos")
_DEFAULT_PARAM = {"box": 1.0, "tent": 1.0, "gaussian": 0.5, "blackman-harris": 1.5, "blurred-box": 0.5, "lanczos": 3.0}
_PARAM_NAME = {"box": "width (px)", "tent": "radius (px)", "gaussian": "stddev (px)",
               "blurred-box": "Gaussian stddev (px)",
               "blackman-harris": "width (px, Cycles' filter_width)", "lanczos": "lobes"}
_MITCHELL = {"mitchell": (1.0 / 3.0, 1.0 / 3.0), "catmullrom": (0.0, 0.5)}


class _Ops:
    """numpy or Dr.Jit elementwise functions, so that one kernel definition serves both."""

    def __init__(self, x):
        if type(x).__module__.split(".")[0] == "drjit":
            import drjit as dr
            self.abs, self.cos, self.sin, self.exp = dr.abs, dr.cos, dr.sin, dr.exp
            self.where, self.maximum, self.erf = dr.select, dr.maximum, dr.erf
        else:
            self.abs, self.cos, self.sin, self.exp = np.abs, np.cos, np.sin, np.exp
            self.where, self.maximum = np.where, np.maximum
            self.erf = lambda x: _ERF(x).astype(np.float64)


_ERF = np.frompyfunc(math.erf, 1, 1)


@dataclass(frozen=True)
class PixelFilter:
    """A separable pixel filter, k(x) k(y), parsed from a spec (:func:`parse`).

    .. list-table::
       :header-rows: 1

       * - Field
         - Units
         - Meaning
       * - ``kind``
         - --
         - one of :data:`KINDS`
       * - ``param``
         - px (lobes for lanczos; unused for mitchell/catmullrom)
         - the kind's parameter (see the module's table)
       * - ``radius``
         - px
         - half-width of the support: k(x) = 0 for |x| > radius
       * - ``variance``
         - px²
         - the 1D kernel's second moment, ∫ x² k / ∫ k (1/12 for the box)
    """

    kind: str
    param: float
    radius: float
    table: np.ndarray = field(repr=False, compare=False)  # (TABLE_SIZE + 1,) inverse CDF of |k|, px
    integral: float = field(repr=False, compare=False)     # ∫ k over the support (1D)
    abs_integral: float = field(repr=False, compare=False)  # ∫ |k|
    variance: float = field(repr=False, compare=False)      # ∫ x² k / ∫ k, px² (1/12 for the box; < 0 possible)

    @property
    def spec(self) -> str:
        return self.kind if self.kind in _MITCHELL else f"{self.kind}:{self.param:g}"

    @property
    def is_identity(self) -> bool:
        """The box of width 1: the uniform in-pixel sample, unchanged."""
        return self.kind == "box" and self.param == 1.0

    @property
    def signed(self) -> bool:
        """Whether the kernel has negative lobes (samples then carry weights ±∫|k|/∫k)."""
        return self.abs_integral > self.integral * (1 + 1e-9)

    @property
    def sign_weight(self) -> float:
        """∫|k| / ∫k: the magnitude of a sample's per-axis weight."""
        return self.abs_integral / self.integral

    def kernel(self, x):
        """k(x), unnormalised, on numpy or Dr.Jit arrays (x in pixels)."""
        ops = _Ops(x)
        ax = ops.abs(x)
        inside = ax <= self.radius
        if self.kind == "box":
            k = 1.0 + 0.0 * ax
        elif self.kind == "tent":
            k = 1.0 - ax / self.param
        elif self.kind == "gaussian":
            s2 = 2.0 * self.param * self.param
            k = ops.exp(-(ax * ax) / s2) - math.exp(-16.0 * self.param * self.param / s2)
        elif self.kind == "blackman-harris":
            v = (2.0 * math.pi) * (x / (2.0 * self.param) + 0.5)
            k = 0.35875 - 0.48829 * ops.cos(v) + 0.14128 * ops.cos(2.0 * v) - 0.01168 * ops.cos(3.0 * v)
        elif self.kind == "blurred-box":
            c = 1.0 / (math.sqrt(2.0) * self.param)
            k = 0.5 * (ops.erf((x + 0.5) * c) - ops.erf((x - 0.5) * c))
        elif self.kind in _MITCHELL:
            B, C = _MITCHELL[self.kind]
            x2, x3 = ax * ax, ax * ax * ax
            near = ((12 - 9 * B - 6 * C) * x3 + (-18 + 12 * B + 6 * C) * x2 + (6 - 2 * B)) / 6.0
            far = ((-B - 6 * C) * x3 + (6 * B + 30 * C) * x2 + (-12 * B - 48 * C) * ax + (8 * B + 24 * C)) / 6.0
            k = ops.where(ax < 1.0, near, far)
        else:  # lanczos
            L = self.param
            safe = ops.where(ax < 1e-6, 1.0, ax)
            k = ops.where(ax < 1e-6, 1.0, L * ops.sin(math.pi * safe) * ops.sin(math.pi * safe / L)
                          / (math.pi * math.pi * safe * safe))
        return ops.where(inside, k, 0.0)

    def density(self, x):
        """The normalised 1D kernel k(x) / ∫k (numpy or Dr.Jit): a pixel's weight of film position offset x."""
        return self.kernel(x) * (1.0 / self.integral)

    def offsets(self, u) -> np.ndarray:
        """Offsets (px) for uniform numbers u in [0, 1) by the inverse-CDF table (numpy)."""
        t = np.asarray(u, dtype=np.float64) * TABLE_SIZE
        i = np.clip(np.floor(t).astype(np.int64), 0, TABLE_SIZE - 1)
        return self.table[i] + (t - i) * (self.table[i + 1] - self.table[i])

    def discrete_kernel(self, subdiv: int = 64) -> np.ndarray:
        """1D weights of the whole-pixel offsets -n..n (sum 1): ∫ over each pixel of the normalised kernel."""
        n = int(math.ceil(self.radius - 0.5))
        x = (np.arange((2 * n + 1) * subdiv) + 0.5) / subdiv - (n + 0.5)
        w = self.kernel(x).reshape(2 * n + 1, subdiv).sum(axis=1)
        return w / w.sum()


def parse(spec) -> PixelFilter:
    """A :class:`PixelFilter` from a spec string (``"blackman-harris:1.5"``, ``"gaussian"``, ...) or a PixelFilter.

    Raises ValueError naming the spec on an unknown kind or a bad parameter.
    """
    if isinstance(spec, PixelFilter):
        return spec
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"pixel_filter: expected a spec string such as 'blackman-harris:1.5', got {spec!r}")
    kind, sep, arg = spec.strip().lower().replace("_", "-").partition(":")
    kind = {"blackmanharris": "blackman-harris", "catmull-rom": "catmullrom"}.get(kind, kind)
    if kind not in KINDS:
        raise ValueError(f"pixel_filter {spec!r}: unknown filter {kind!r}; expected one of {', '.join(KINDS)}")
    if kind in _MITCHELL:
        if sep:
            raise ValueError(f"pixel_filter {spec!r}: {kind} takes no parameter (its radius is 2 px)")
        return _build(kind, 0.0, 2.0)
    try:
        param = float(arg) if sep else _DEFAULT_PARAM[kind]
    except ValueError:
        raise ValueError(f"pixel_filter {spec!r}: the {_PARAM_NAME[kind]} must be a number, got {arg!r}") from None
    if not (math.isfinite(param) and param > 0):
        raise ValueError(f"pixel_filter {spec!r}: the {_PARAM_NAME[kind]} must be finite and > 0, got {param!r}")
    if kind == "lanczos" and param != int(param):
        raise ValueError(f"pixel_filter {spec!r}: the lanczos lobes must be an integer, got {param!r}")
    radius = {"box": param / 2, "tent": param, "gaussian": 4 * param, "blackman-harris": param,
              "blurred-box": 0.5 + 4 * param,
              "lanczos": param}[kind]
    if radius > 16:
        raise ValueError(f"pixel_filter {spec!r}: support radius {radius:g} px is over 16 px")
    return _build(kind, param, radius)


@functools.lru_cache(maxsize=64)
def _build(kind, param, radius) -> PixelFilter:
    """The filter with its inverse-CDF table (built once per filter: every sensor, mosaic ones too, parses its spec)."""
    proto = PixelFilter(kind, float(param), float(radius), np.zeros(0), 1.0, 1.0, 0.0)
    x = (np.arange(_FINE) + 0.5) / _FINE * (2 * radius) - radius
    k = proto.kernel(x)
    dx = 2 * radius / _FINE
    integral, abs_integral = float(k.sum() * dx), float(np.abs(k).sum() * dx)
    if not integral > 0:
        raise ValueError(f"pixel_filter {kind}:{param:g}: the kernel integrates to {integral:g}, not > 0")
    cdf = np.concatenate([[0.0], np.cumsum(np.abs(k))])
    cdf /= cdf[-1]
    edges = np.linspace(-radius, radius, _FINE + 1)
    table = np.interp(np.linspace(0.0, 1.0, TABLE_SIZE + 1), cdf, edges)
    variance = float(np.sum(k * x * x) * dx) / integral
    return PixelFilter(kind, float(param), float(radius), table, integral, abs_integral, variance)


# --------------------------------------------------------------------------
# Scenes with the target's filter
# --------------------------------------------------------------------------

def rfilter_spec(rf) -> str | None:
    """The spec here of a Mitsuba ``rfilter`` object (same kernel: the module's table), or None for one this
    module does not have (Mitchell–Netravali with other B, C than 1/3, 1/3; a plugin of another's)."""
    name, r = rf.class_name(), float(rf.radius())
    if name == "BoxFilter":
        return "box" if abs(r - 0.5) < 1e-6 else f"box:{2 * r:g}"
    if name == "GaussianFilter":
        return f"gaussian:{r / 4:g}"  # Mitsuba's radius is 4 stddev
    if name == "TentFilter":
        return f"tent:{r:g}"
    if name == "CatmullRomFilter":
        return "catmullrom"
    if name == "LanczosSincFilter":
        return f"lanczos:{r:g}"  # its radius is its lobe count
    if name == "MitchellNetravaliFilter":
        b, c = (float(x) for x in re.findall(r"\b[BC]=([0-9.]+)", str(rf)))
        return "mitchell" if abs(b - 1 / 3) < 1e-4 and abs(c - 1 / 3) < 1e-4 else None
    return None
