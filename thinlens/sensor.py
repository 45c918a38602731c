"""The ``dr_thinlens`` sensor: the lesson's thin-lens camera as a Mitsuba plugin.

The camera of "Ray Tracing in One Weekend" (``../shared/seed/thin_lens_lesson.txt``):
a pinhole camera whose viewport sits on the focal plane at ``focus_dist``, with
ray origins spread over a *defocus disk* of radius

    defocus_radius = focus_dist * tan(defocus_angle / 2)

around the camera centre, perpendicular to the view direction. A pixel sample
picks a point on the focal plane (it does not move with the aperture), a lens
sample picks a point on the disk, and the ray goes from the disk through the
focal-plane point. Points on the focal plane are sharp; others spread into a
circle of confusion.

With ``aperture_radius = focus_dist * tan(defocus_angle / 2)`` this is exactly
Mitsuba's built-in ``thinlens`` (same projection, same clip planes, same lens
map for the ``concentric`` aperture, same sample dimensions), so for one seed
the two render the same image up to float rounding. Written in Python on Dr.Jit,
it is traced into the same kernel as the C++ sensors and is differentiable in
``focus_dist`` and ``defocus_angle``.

Camera space is Mitsuba's: the camera looks down +z, the lens is the disk
z = 0 of radius ``defocus_radius``, and ``to_world`` places it in the scene.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from . import aperture as _aperture
from . import filters as _filters
from . import lensterms as _lensterms

#: The variant whose ``mi.Sensor`` this module's class subclasses
#: (``thinlens.set_variant`` reloads the module on a switch).
VARIANT = mi.variant()

FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")

DEFAULTS = dict(focus_dist=10.0, defocus_angle=0.0, fov=40.0, fov_axis="x",
                near_clip=1e-2, far_clip=1e4, aperture="concentric", pixel_filter="box")


# --------------------------------------------------------------------------
# Parameter checks, shared by the sensor, the render API and the fitter
# --------------------------------------------------------------------------

def check_focus_dist(value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"focus_dist must be finite and > 0 (world units), got {value!r}")
    return v


def check_defocus_angle(value) -> float:
    v = float(value)
    if not (math.isfinite(v) and 0.0 <= v < 180.0):
        raise ValueError(f"defocus_angle must be in [0, 180) degrees, got {value!r}")
    return v


def defocus_radius(focus_dist: float, defocus_angle: float) -> float:
    """Radius of the defocus disk in world units: focus_dist * tan(defocus_angle/2) (:func:`lensterms.aperture_radius`)."""
    return _lensterms.aperture_radius(check_focus_dist(focus_dist), check_defocus_angle(defocus_angle))


def x_fov_from(fov: float, fov_axis: str, aspect: float) -> float:
    """Horizontal field of view (degrees) from ``fov`` along ``fov_axis``, as Mitsuba's parse_fov."""
    fov = float(fov)
    if not (math.isfinite(fov) and 0.0 < fov < 180.0):
        raise ValueError(f"fov must be in (0, 180) degrees, got {fov!r}")
    axis = str(fov_axis).lower()
    if axis not in FOV_AXES:
        raise ValueError(f"fov_axis: unknown value {fov_axis!r}; expected one of {', '.join(FOV_AXES)}")
    if axis == "smaller":
        axis = "y" if aspect > 1 else "x"
    elif axis == "larger":
        axis = "x" if aspect > 1 else "y"
    half = math.radians(fov) / 2.0
    if axis == "x":
        return fov
    if axis == "y":
        return math.degrees(2.0 * math.atan(math.tan(half) * aspect))
    diagonal = 2.0 * math.tan(half)
    width = diagonal / math.sqrt(1.0 + 1.0 / (aspect * aspect))
    return math.degrees(2.0 * math.atan(width / 2.0))


def _scalar(x) -> float:
    """A Python float from a Dr.Jit scalar/width-1 array (or a float)."""
    if isinstance(x, (int, float)):
        return float(x)
    return float(np.asarray(dr.detach(x)).ravel()[0])


def _matrix(transform) -> np.ndarray:
    """4x4 float64 matrix of any Mitsuba transform (scalar or JIT, float or double)."""
    return np.array(transform.matrix, dtype=np.float64).reshape(4, 4)


def _check_rigid(m: np.ndarray, name="to_world"):
    lin = m[:3, :3]
    err = np.abs(lin.T @ lin - np.eye(3)).max()
    if err > 1e-4 or abs(m[3, 3] - 1) > 1e-6 or np.abs(m[3, :3]).max() > 1e-6:
        raise ValueError(f"{name}: scale, shear or projection in the camera-to-world transform is not allowed "
                         f"(max |R^T R - I| = {err:.3g})")


class DrThinLensSensor(mi.Sensor):
    """Thin-lens perspective camera (``dr_thinlens``), differentiable in its lens.

    .. list-table::
       :header-rows: 1

       * - Parameter
         - Type
         - Description
         - Default
       * - ``focus_dist``
         - float, world units, > 0
         - Distance from the lens to the focal plane (the lesson's ``focus_dist``).
           Differentiable; exposed by ``traverse()``.
         - 10
       * - ``defocus_angle``
         - float, degrees, in [0, 180)
         - Apex angle of the cone from a focal-plane point to the defocus disk
           (the lesson's ``defocus_angle``). 0 is an exact pinhole and asks the
           sampler for no aperture sample. Differentiable; exposed by ``traverse()``.
         - 0
       * - ``fov``
         - float, degrees, in (0, 180)
         - Field of view along ``fov_axis``. ``focal_length`` (35 mm equivalent,
           e.g. ``"50mm"``) is accepted instead, as in Mitsuba's ``perspective``.
         - 40
       * - ``fov_axis``
         - string
         - ``x``, ``y``, ``diagonal``, ``smaller`` or ``larger``, as Mitsuba's ``perspective``.
         - ``x``
       * - ``to_world``
         - transform
         - Camera pose (rigid; scale is rejected).
         - identity
       * - ``near_clip``, ``far_clip``
         - float, world units
         - Clip distances along the view axis, as Mitsuba.
         - 1e-2, 1e4
       * - ``aperture``
         - string
         - ``concentric`` (Shirley–Chiu map of the 2D sample, as the built-in) or
           ``rejection`` (the lesson's ``random_in_unit_disk``).
         - ``concentric``
       * - ``pixel_filter``
         - string (a :mod:`thinlens.filters` spec; widths in pixels)
         - The pixel (reconstruction) filter by importance sampling: each sample's
           film position is its pixel's centre plus an offset drawn, in x and y
           separately, from the filter (``blackman-harris:1.5`` is Blender Cycles'
           default; ``gaussian:0.5``, ``tent:1``, ``mitchell``, ``catmullrom``,
           ``lanczos:3`` are Mitsuba's rfilters; ``box`` is the uniform in-pixel
           sample, unchanged). The sample still counts in its own pixel only, so
           keep the film's rfilter a box. Applied in the image's pixel coordinates
           (a mosaic's tile), independent of the lens.
         - ``box``

    Derived quantities, recomputed by ``parameters_changed()`` whenever a
    parameter changes: ``defocus_radius = focus_dist * tan(defocus_angle / 2)``
    and whether an aperture sample is needed.

    Methods (Mitsuba's Sensor interface):

    - ``sample_ray(time, sample1, sample2, sample3, active)``: sample2 picks the
      film position (its focal-plane point), sample3 the lens point.
    - ``sample_ray_differential(...)``: the same ray plus the rays through the
      focal-plane points one pixel to the right and below, from the same lens
      point (as the built-in).
    - ``sample_direction(it, sample, active)``: from a world point, sample a lens
      point (sample -> disk) and return the ``DirectionSample3f`` towards it
      (``uv`` = film position in pixels, ``pdf`` in solid angle at the point,
      ``delta`` for a pinhole) with the importance weight; used by light tracing
      and by the edge term of the lens derivatives.
    - ``bbox()``: the defocus disk's bounds in world space.
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        film = self.film()
        size = film.size()
        self._tiles = self._read_tiles(props, size)
        # one image's resolution (the whole film, or the image a mosaic's tiles show: thinlens.mosaic)
        self._resolution = self._image_size(props, size)
        aspect = self._resolution[0] / self._resolution[1]

        if "fov" in props and "focal_length" in props:
            raise ValueError("fov and focal_length: give one of them, not both")
        if "focal_length" in props:
            fl = props.get("focal_length")
            fl = float(str(fl).lower().removesuffix("mm"))
            if not (math.isfinite(fl) and fl > 0):
                raise ValueError(f"focal_length must be > 0 mm, got {props.get('focal_length')!r}")
            fov, axis = math.degrees(2.0 * math.atan(math.hypot(36.0, 24.0) / (2.0 * fl))), "diagonal"
        else:
            fov = props.get("fov", DEFAULTS["fov"])
            axis = props.get("fov_axis", DEFAULTS["fov_axis"])
        self.x_fov = mi.Float(x_fov_from(fov, axis, aspect))

        self.near_clip = float(props.get("near_clip", DEFAULTS["near_clip"]))
        self.far_clip = float(props.get("far_clip", DEFAULTS["far_clip"]))
        if not (0.0 < self.near_clip < self.far_clip and math.isfinite(self.far_clip)):
            raise ValueError(f"near_clip/far_clip must satisfy 0 < near_clip < far_clip < inf, "
                             f"got {self.near_clip!r}, {self.far_clip!r}")

        self.aperture = _aperture.check_aperture(str(props.get("aperture", DEFAULTS["aperture"])))
        self._init_pixel_filter(str(props.get("pixel_filter", DEFAULTS["pixel_filter"])), film)
        self.focus_dist = mi.Float(check_focus_dist(props.get("focus_dist", DEFAULTS["focus_dist"])))
        self.defocus_angle = mi.Float(check_defocus_angle(props.get("defocus_angle", DEFAULTS["defocus_angle"])))

        m = _matrix(props.get("to_world", mi.ScalarTransform4f()))
        _check_rigid(m)
        self.to_world = mi.Transform4f(np.ascontiguousarray(m, dtype=np.float32))

        self.parameters_changed([])

    # ------------------------------------------------------------------
    # Derived quantities: computed once, where parameters change
    # ------------------------------------------------------------------

    def _read_tiles(self, props, size):
        """Tiles across and down the film: one image (``thinlens.mosaic`` has more)."""
        return (1, 1)

    def _image_size(self, props, size):
        """(width, height) in pixels of the image the projection maps to [0, 1]^2: the film's."""
        return (int(size[0]) // self._tiles[0], int(size[1]) // self._tiles[1])

    def _init_pixel_filter(self, spec, film):
        """Parse ``pixel_filter``; its inverse-CDF table as a Dr.Jit array, and the pixel grid it applies on."""
        self.pixel_filter = _filters.parse(spec)
        self._position_res = self._filter_grid(film)
        if not self.pixel_filter.is_identity:
            self._filter_table = mi.Float(self.pixel_filter.table.astype(np.float32))

    def _filter_grid(self, film):
        """Pixels of the image a film position addresses (the crop window's), on which the filter applies."""
        crop = film.crop_size()
        return (int(crop[0]), int(crop[1]))

    def _filter_offset(self, u):
        """A pixel filter offset (px) for a uniform number u, and its sign weight (None for a kernel >= 0)."""
        pf, n = self.pixel_filter, _filters.TABLE_SIZE
        t = u * n
        i = mi.UInt32(dr.clip(dr.floor(t), 0, n - 1))
        lo = dr.gather(mi.Float, self._filter_table, i)
        hi = dr.gather(mi.Float, self._filter_table, i + 1)
        offset = dr.fma(t - mi.Float(i), hi - lo, lo)
        if not pf.signed:
            return offset, None
        c = pf.sign_weight
        return offset, dr.select(pf.kernel(offset) < 0, -c, c)

    def filter_position(self, position):
        """The pixel filter's film position for an image position in [0, 1]^2, and the sample's weight (or None).

        ``position`` = (pixel + u) / resolution with u uniform in the pixel; the
        result is (pixel + 1/2 + offset(u)) / resolution, offset drawn from the
        filter by inverse CDF (x and y separately). The identity for ``box``.
        """
        if self.pixel_filter.is_identity:
            return position, None
        res = mi.ScalarVector2f(*self._position_res)
        p = position * res
        pixel = dr.floor(p)
        u = p - pixel
        ox, wx = self._filter_offset(u.x)
        oy, wy = self._filter_offset(u.y)
        out = (pixel + 0.5 + mi.Vector2f(ox, oy)) / res
        return mi.Point2f(out.x, out.y), (None if wx is None else wx * wy)

    def _check_lens(self) -> bool:
        """Validate focus_dist and defocus_angle; whether the camera is a pinhole."""
        check_focus_dist(_scalar(self.focus_dist))
        return check_defocus_angle(_scalar(self.defocus_angle)) == 0.0

    def parameters_changed(self, keys=[]):
        pinhole = self._check_lens()
        _check_rigid(_matrix(self.to_world))
        if not keys or "x_fov" in keys or "near_clip" in keys or "far_clip" in keys:
            self._update_projection()

        # defocus_radius = focus_dist * tan(defocus_angle / 2), kept on the AD graph
        self.defocus_radius = _lensterms.aperture_radius(self.focus_dist, self.defocus_angle)
        # Opaque: the lens values are kernel inputs, not literals baked into the kernel, so a new
        # focus_dist/defocus_angle reuses the compiled kernel instead of recompiling (~1-4 s each).
        dr.make_opaque(self.focus_dist, self.defocus_angle, self.defocus_radius)
        self.is_pinhole = pinhole
        # A pinhole draws no lens sample, exactly as Mitsuba's ``perspective``.
        self.m_needs_sample_3 = not self.is_pinhole
        self._disk = _aperture.unit_disk(self.aperture)
        super().parameters_changed(keys)

    def _projection_window(self):
        """(size, crop size, crop offset) of the image the projection maps to [0, 1]^2: the film's."""
        film = self.film()
        return film.size(), film.crop_size(), film.crop_offset()

    def _update_projection(self):
        x_fov = _scalar(self.x_fov)
        if not (0.0 < x_fov < 180.0):
            raise ValueError(f"x_fov must be in (0, 180) degrees, got {x_fov!r}")
        camera_to_sample = mi.perspective_projection(*self._projection_window(), x_fov, self.near_clip, self.far_clip)
        m = _matrix(camera_to_sample)
        m_inv = np.linalg.inv(m)
        self._camera_to_sample = mi.ProjectiveTransform4f(np.ascontiguousarray(m, dtype=np.float32))
        self._sample_to_camera = mi.ProjectiveTransform4f(np.ascontiguousarray(m_inv, dtype=np.float32))

        def unproject(x, y):
            p = m_inv @ np.array([x, y, 0.0, 1.0])
            return p[:3] / p[3]
        p0 = unproject(0.0, 0.0)
        res = self._resolution
        # Position differentials on the near plane, one pixel right / down.
        self._dx = mi.Vector3f(*map(float, unproject(1.0 / res[0], 0.0) - p0))
        self._dy = mi.Vector3f(*map(float, unproject(0.0, 1.0 / res[1]) - p0))
        # Image rectangle on the plane z = 1, for the importance function.
        p1 = unproject(1.0, 1.0)
        lo = np.minimum(p0[:2] / p0[2], p1[:2] / p1[2])
        hi = np.maximum(p0[:2] / p0[2], p1[:2] / p1[2])
        self._normalization = float(1.0 / np.prod(hi - lo))

    def traverse(self, cb):
        super().traverse(cb)
        cb.put("focus_dist", self.focus_dist, mi.ParamFlags.Differentiable)
        cb.put("defocus_angle", self.defocus_angle, mi.ParamFlags.Differentiable)
        cb.put("x_fov", self.x_fov, mi.ParamFlags.NonDifferentiable)
        cb.put("to_world", self.to_world, mi.ParamFlags.NonDifferentiable)

    # ------------------------------------------------------------------
    # The lesson's geometry
    # ------------------------------------------------------------------

    def lens_at(self, position_sample):
        """(image position in [0, 1]^2, focus_dist, defocus_radius) of a film sample: one lens for the whole film."""
        return position_sample, self.focus_dist, self.defocus_radius

    def defocus_disk_sample(self, aperture_sample, radius=None) -> mi.Point3f:
        """A point of the defocus disk (camera space, z = 0) for a 2D sample (``radius``: the sensor's)."""
        if self.is_pinhole:
            return mi.Point3f(0.0)
        radius = self.defocus_radius if radius is None else radius
        u = self._disk(aperture_sample)
        return mi.Point3f(radius * u.x, radius * u.y, 0.0)

    def near_point(self, position_sample) -> mi.Point3f:
        """The image position's point on the near plane (camera space)."""
        return self._sample_to_camera @ mi.Point3f(position_sample.x, position_sample.y, 0.0)

    def focus_point(self, near_p, focus_dist=None) -> mi.Point3f:
        """The pixel sample's point on the focal plane z = focus_dist (``focus_dist``: the sensor's)."""
        return near_p * ((self.focus_dist if focus_dist is None else focus_dist) / near_p.z)

    def _world_ray(self, lens_p, d, time, wavelengths):
        """World-space ray from lens point along camera-space direction d, clipped as Mitsuba."""
        ray = mi.Ray3f()
        ray.time = time
        ray.wavelengths = wavelengths
        inv_z = dr.rcp(d.z)
        near_t = self.near_clip * inv_z
        far_t = self.far_clip * inv_z
        ray.d = self.to_world @ d
        ray.o = self.to_world @ lens_p + ray.d * near_t
        ray.maxt = far_t - near_t
        return ray

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        wavelengths, wav_weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), sample1, active)
        position, focus_dist, radius = self.lens_at(sample2)
        position, weight = self.filter_position(position)
        lens_p = self.defocus_disk_sample(sample3, radius)
        focus_p = self.focus_point(self.near_point(position), focus_dist)
        d = dr.normalize(mi.Vector3f(focus_p - lens_p))
        return self._world_ray(lens_p, d, time, wavelengths), _weighted(wav_weight, weight)

    def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
        wavelengths, wav_weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), sample1, active)
        position, focus_dist, radius = self.lens_at(sample2)
        position, weight = self.filter_position(position)
        lens_u = mi.Point2f(0.0) if self.is_pinhole else self._disk(sample3)
        ray = self.lens_ray(position, lens_u, time, wavelengths, focus_dist, radius)
        return ray, _weighted(wav_weight, weight)

    def lens_ray(self, position, lens_u, time, wavelengths, focus_dist=None, radius=None):
        """The ray differential from unit-disk point ``lens_u`` (scaled by the defocus radius) through the
        focal-plane point of film position ``position`` in [0, 1]^2, with the rays through the points one pixel
        right and below from the same lens point (as the built-in). ``focus_dist``/``radius``: the sensor's."""
        radius = self.defocus_radius if radius is None else radius
        focus_dist = self.focus_dist if focus_dist is None else focus_dist
        lens_p = mi.Point3f(radius * lens_u.x, radius * lens_u.y, 0.0)
        near_p = self.near_point(position)
        scale = focus_dist / near_p.z
        focus_p = near_p * scale
        focus_px = (near_p + self._dx) * scale
        focus_py = (near_p + self._dy) * scale
        d = dr.normalize(mi.Vector3f(focus_p - lens_p))
        r = self._world_ray(lens_p, d, time, wavelengths)

        ray = mi.RayDifferential3f(r)
        ray.o_x = ray.o
        ray.o_y = ray.o
        ray.d_x = self.to_world @ dr.normalize(mi.Vector3f(focus_px - lens_p))
        ray.d_y = self.to_world @ dr.normalize(mi.Vector3f(focus_py - lens_p))
        ray.has_differentials = True
        return ray

    # ------------------------------------------------------------------
    # World point -> lens point and film position
    # ------------------------------------------------------------------

    def film_position(self, p_camera, lens_p):
        """Film position in [0,1]^2 of the ray from ``lens_p`` through camera-space point ``p_camera``.

        The ray crosses the focal plane at lens_p + (p - lens_p) * focus_dist / p.z; that
        focal-plane point projects to the film like a pinhole ray through it.
        """
        v = p_camera - lens_p
        focus_p = lens_p + v * (self.focus_dist / v.z)
        s = self._camera_to_sample @ focus_p
        return mi.Point2f(s.x, s.y)

    def importance(self, d_local):
        """Directional importance (per unit solid angle, lens cosine included) of a camera-space direction."""
        ct = d_local.z
        inv_ct = dr.rcp(ct)
        return dr.select(ct > 0, self._normalization * inv_ct * inv_ct * inv_ct, 0.0)

    def sample_direction(self, it, sample, active=True):
        if not self.pixel_filter.is_identity:
            raise NotImplementedError(f"dr_thinlens: light tracing (sample_direction) with pixel_filter "
                                      f"{self.pixel_filter.spec!r} is not supported; use a camera-ray integrator")
        to_local = self.to_world.inverse()
        ref_p = to_local @ it.p
        lens_p = self.defocus_disk_sample(sample)
        v = ref_p - lens_p
        dist = dr.norm(v)
        inv_dist = dr.rcp(dist)
        d_local = v * inv_dist

        uv = self.film_position(ref_p, lens_p)
        valid = (active & (ref_p.z >= self.near_clip) & (ref_p.z <= self.far_clip) & (d_local.z > 0)
                 & (uv.x >= 0) & (uv.x <= 1) & (uv.y >= 0) & (uv.y <= 1))

        ds = dr.zeros(mi.DirectionSample3f)
        ds.uv = mi.Point2f(uv.x * self._resolution[0], uv.y * self._resolution[1])
        ds.p = self.to_world @ lens_p
        ds.d = (ds.p - it.p) * inv_dist
        ds.dist = dist
        ds.n = self.to_world @ mi.Normal3f(0.0, 0.0, 1.0)
        ds.time = it.time
        # pdf 0 where the point is not seen (off the film, behind, clipped): as Mitsuba's
        # thinlens and perspective, so that callers that test pdf > 0 skip those samples.
        if self.is_pinhole:
            ds.pdf = dr.select(valid, 1.0, 0.0)
            ds.delta = mi.Bool(True)
        else:
            # area density 1/(pi r^2) on the lens, in solid angle at the reference point
            area = dr.pi * dr.square(self.defocus_radius)
            ds.pdf = dr.select(valid, dr.square(dist) / (d_local.z * area), 0.0)
            ds.delta = mi.Bool(False)
        weight = self.importance(d_local) * dr.square(inv_dist)
        return ds, mi.Spectrum(dr.select(valid, weight, 0.0))

    def bbox(self):
        r = float(np.max(np.asarray(dr.detach(self.defocus_radius))))  # the widest lens (of a mosaic's tiles)
        m = _matrix(self.to_world)
        c, ex, ey = m[:3, 3], m[:3, 0], m[:3, 1]
        half = r * (np.abs(ex) + np.abs(ey))
        return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*(c - half)), mi.ScalarPoint3f(*(c + half)))

    def to_string(self):
        return (f"DrThinLensSensor[focus_dist={_scalar(self.focus_dist)}, "
                f"defocus_angle={_scalar(self.defocus_angle)}, x_fov={_scalar(self.x_fov)}, "
                f"aperture={self.aperture!r}, pixel_filter={self.pixel_filter.spec!r}, near_clip={self.near_clip}, far_clip={self.far_clip}, "
                f"film={self.film()}]")


def _weighted(wav_weight, weight):
    return wav_weight if weight is None else wav_weight * weight


def register():
    """Register ``dr_thinlens`` for the active Mitsuba variant."""
    mi.register_sensor("dr_thinlens", lambda props: DrThinLensSensor(props))
