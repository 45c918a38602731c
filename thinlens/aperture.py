"""Aperture sampling: map the sampler's 2D sample to a point of the unit disk.

Two maps, both uniform in area on the disk:

``concentric``
    Shirley & Chiu's concentric map (``mi.warp.square_to_uniform_disk_concentric``),
    the one Mitsuba's built-in ``thinlens`` uses. It is a bijection of the square
    onto the disk, so it keeps the stratification of the sampler's 2D sample and,
    for the same sample, gives exactly the built-in's lens point.

``rejection``
    The lesson's ``random_in_unit_disk``: draw a point of the square [-1, 1]^2 and
    retry until it falls inside the disk. Vectorised: the first try is the
    sampler's own sample, later tries come from a TEA hash seeded by the bits of
    that sample (stateless, deterministic, independent per lane), inside a
    symbolic Dr.Jit loop. Rejected lanes lose the sampler's stratification; the
    expected number of tries is 4/pi.

The edge term's estimator (``thinlens.edges``) draws its lens points with a
third map, :func:`polar` (not a sensor option).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

APERTURES = ("concentric", "rejection")

#: Enough retries that a lane is still outside the disk with probability
#: (1 - pi/4)^64 ~ 1e-43, i.e. never in float32 sample counts.
_MAX_TRIES = 64


def check_aperture(name: str) -> str:
    if name not in APERTURES:
        raise ValueError(f"aperture: unknown value {name!r}; expected one of {', '.join(APERTURES)}")
    return name


def concentric(sample: mi.Point2f) -> mi.Point2f:
    """Unit-disk point from the concentric (Shirley–Chiu) map of ``sample``."""
    return mi.warp.square_to_uniform_disk_concentric(sample)


def polar(sample: mi.Point2f) -> mi.Point2f:
    """Unit-disk point from the polar map r = sqrt(x), phi = 2 pi y (``mi.warp.square_to_uniform_disk``)."""
    return mi.warp.square_to_uniform_disk(sample)


def rejection(sample: mi.Point2f) -> mi.Point2f:
    """Unit-disk point by rejection from the square, as ``random_in_unit_disk``."""
    p = mi.Point2f(2.0 * sample.x - 1.0, 2.0 * sample.y - 1.0)
    if dr.is_jit_v(mi.Float):
        seed = dr.reinterpret_array(mi.UInt32, sample.x) ^ (
            dr.reinterpret_array(mi.UInt32, sample.y) * mi.UInt32(0x9E3779B9))
        i = mi.UInt32(0)

        def cond(p, i):
            return (dr.squared_norm(p) >= 1.0) & (i < _MAX_TRIES)

        def body(p, i):
            x = mi.sample_tea_float32(seed, 2 * i)
            y = mi.sample_tea_float32(seed, 2 * i + 1)
            return mi.Point2f(2.0 * x - 1.0, 2.0 * y - 1.0), i + 1

        p, i = dr.while_loop((p, i), cond, body, labels=("p", "i"), label="random_in_unit_disk")
        return p
    # scalar variants: plain Python loop
    import struct
    seed = struct.unpack("<I", struct.pack("<f", float(sample.x)))[0] ^ (
        (struct.unpack("<I", struct.pack("<f", float(sample.y)))[0] * 0x9E3779B9) & 0xFFFFFFFF)
    i = 0
    while p.x * p.x + p.y * p.y >= 1.0 and i < _MAX_TRIES:
        p = mi.Point2f(2.0 * mi.sample_tea_float32(seed, 2 * i) - 1.0,
                       2.0 * mi.sample_tea_float32(seed, 2 * i + 1) - 1.0)
        i += 1
    return p


def unit_disk(name: str):
    """The sampling function for aperture ``name``."""
    return {"concentric": concentric, "rejection": rejection}[check_aperture(name)]
