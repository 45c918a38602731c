"""Many lenses in one launch: a film that is a mosaic of images of one camera, each at its own lens.

A small image costs its launch's fixed overhead (tracing the integrator,
scheduling the kernel) more than its samples: the fit's blind grid renders 96
images of 64x48 pixels at 8 spp, and one by one they took 3-6 renders at the
final settings, where their samples are one. :func:`thinlens.render.render_lenses`
puts them side by side on one film and renders it once, with

- ``dr_thinlens_mosaic`` (:class:`LensMosaicSensor`): the ``dr_thinlens`` camera
  whose film position picks a tile, and the tile its lens; within the tile the
  ray is that of the image at that lens;
- ``dr_mosaic_independent`` (:class:`MosaicSampler`): Mitsuba's ``independent``
  sampler with each sample's random stream chosen by its position *within its
  tile*, so that every tile draws the samples of a single render with the same
  seed. The tiles are then the separate renders (up to float rounding of the
  film position), with the common random numbers across lenses that the grid's
  comparisons rely on.

Both are registered with ``dr_thinlens`` for the active variant.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .sensor import DrThinLensSensor, check_defocus_angle, check_focus_dist

#: The variant whose ``mi.Sensor`` and ``mi.Sampler`` this module's classes subclass.
VARIANT = mi.variant()


class LensMosaicSensor(DrThinLensSensor):
    """``dr_thinlens_mosaic``: a film holding a grid of images of the dr_thinlens camera, each at its own lens.

    Tile ``i`` (row-major) is the camera's image at ``focus_dist[i]``,
    ``defocus_angle[i]``. Parameters: those of ``dr_thinlens`` (``focus_dist``,
    ``defocus_angle``: one value for all tiles, or one per tile through
    ``traverse()``; ``pixel_filter``, applied within each tile: a sample stays in
    its pixel of its tile, its offset may look past the tile's border as a
    single render's looks past the image's), and

    .. list-table::
       :header-rows: 1

       * - Parameter
         - Type
         - Description
         - Default
       * - ``tiles_x``, ``tiles_y``
         - int, >= 1
         - Tiles across and down; the film's size is a multiple of them, with no crop window.
         - 1, 1
       * - ``image_width``, ``image_height``
         - int, pixels
         - The camera's image, of which each tile shows a window (its fov and projection are
           this image's).
         - the tile's size
       * - ``tile_offsets``
         - string, pixels
         - Each tile's window: its top-left pixel in the image, ``"x y"`` per tile, comma-separated
           (a window lies inside the image).
         - ``"0 0"`` for every tile

    Rays only (``sample_ray``, ``sample_ray_differential``): a light path that
    reaches the lens would belong to every tile at once, so
    ``sample_direction`` refuses. Primal renders only (no lens derivatives).
    """

    def _read_tiles(self, props, size):
        tiles = (int(props.get("tiles_x", 1)), int(props.get("tiles_y", 1)))
        if min(tiles) < 1 or size[0] % tiles[0] or size[1] % tiles[1]:
            raise ValueError(f"tiles_x, tiles_y: {tiles} must be >= 1 and divide the film's size {tuple(size)}")
        if tuple(self.film().crop_size()) != tuple(size):
            raise ValueError("dr_thinlens_mosaic: the film must have no crop window")
        return tiles

    def _image_size(self, props, size):
        tile = (int(size[0]) // self._tiles[0], int(size[1]) // self._tiles[1])
        image = (int(props.get("image_width", tile[0])), int(props.get("image_height", tile[1])))
        self._tile_size = tile
        self._offsets = parse_offsets(props.get("tile_offsets", ""), self._tiles[0] * self._tiles[1], tile, image)
        if self._offsets is not None:
            self._offset_x, self._offset_y = (mi.Float(self._offsets[:, i].astype(np.float32)) for i in (0, 1))
        elif image != tile:
            raise ValueError(f"image_width, image_height: {image} differ from the tile's {tile}: give tile_offsets")
        return image

    def _filter_grid(self, film):
        return self._resolution  # lens_at gives positions in the image a tile shows (all of it, or a window)

    def _check_lens(self) -> bool:
        n = self._tiles[0] * self._tiles[1]
        for name, check in (("focus_dist", check_focus_dist), ("defocus_angle", check_defocus_angle)):
            v = np.asarray(dr.detach(getattr(self, name)), dtype=np.float64).ravel()
            if v.size not in (1, n):
                raise ValueError(f"{name}: {v.size} values for {n} tiles")
            for x in v:
                check(x)
            if v.size == 1 and n > 1:
                setattr(self, name, mi.Float(np.full(n, v[0], dtype=np.float32)))
        return False  # every tile draws its lens sample (a zero-radius tile maps it to the centre)

    def _projection_window(self):
        res = mi.ScalarVector2u(*self._resolution)
        return res, res, mi.ScalarPoint2u(0, 0)

    def lens_at(self, position_sample):
        """The position within its tile, in [0, 1]^2, and the tile's lens (focus_dist, defocus_radius)."""
        nx, ny = self._tiles
        x, y = position_sample.x * nx, position_sample.y * ny
        tx = dr.clip(dr.floor(x), 0, nx - 1)
        ty = dr.clip(dr.floor(y), 0, ny - 1)
        tile = mi.UInt32(ty) * nx + mi.UInt32(tx)
        u = mi.Point2f(x - tx, y - ty)
        if self._offsets is not None:  # the tile's window of the image
            (tw, th), (w, h) = self._tile_size, self._resolution
            u = mi.Point2f((dr.gather(mi.Float, self._offset_x, tile) + u.x * tw) / w,
                           (dr.gather(mi.Float, self._offset_y, tile) + u.y * th) / h)
        return u, dr.gather(mi.Float, self.focus_dist, tile), dr.gather(mi.Float, self.defocus_radius, tile)

    def sample_direction(self, it, sample, active=True):
        raise NotImplementedError("dr_thinlens_mosaic traces rays from the camera only (no light tracing)")

    def to_string(self):
        return (f"LensMosaicSensor[tiles={self._tiles}, tile={self._resolution}, aperture={self.aperture!r}, "
                f"pixel_filter={self.pixel_filter.spec!r}]")


class MosaicSampler(mi.Sampler):
    """``dr_mosaic_independent``: Mitsuba's ``independent`` sampler, with each tile drawing a single render's streams.

    Mitsuba's render gives wavefront lane ``i`` the pixel ``i // spp`` (row-major
    over the film) and sample ``i % spp``, and the independent sampler seeds
    lane ``i``'s PCG32 with ``sample_tea_32(base_seed + seed, i)``. Here the
    index is the lane's within its tile, ``(y_t * width + x_t) * spp + s``
    with ``(x_t, y_t)`` the pixel's position in its tile: every tile draws
    exactly the numbers that a single render of the tile's size draws with
    the same seed.

    .. list-table::
       :header-rows: 1

       * - Parameter
         - Type
         - Description
         - Default
       * - ``sample_count``
         - int
         - Samples per pixel.
         - 4
       * - ``seed``
         - int
         - Seed offset, as ``independent``'s.
         - 0
       * - ``tile_width``, ``tile_height``, ``film_width``, ``film_height``
         - int, pixels
         - A tile's size, and the whole film's.
         - 1
       * - ``image_width``, ``tile_offsets``
         - int, string (pixels)
         - As the mosaic sensor's: with windows, a sample's stream is that of its pixel *in the
           image*, so a window draws the numbers of the same pixels of a single render.
         - the tile's width, none
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self._props = {k: int(props.get(k, d)) for k, d in
                       (("sample_count", 4), ("seed", 0), ("tile_width", 1), ("tile_height", 1), ("film_width", 1),
                        ("film_height", 1))}
        self._props["image_width"] = int(props.get("image_width", self._props["tile_width"]))
        self._props["tile_offsets"] = str(props.get("tile_offsets", ""))
        self._base_seed = self._props["seed"]
        self._tile = (self._props["tile_width"], self._props["tile_height"])
        self._film = (self._props["film_width"], self._props["film_height"])
        if min(self._tile) < 1 or self._film[0] % self._tile[0] or self._film[1] % self._tile[1]:
            raise ValueError(f"tile size {self._tile} must divide the film's size {self._film}")
        n = (self._film[0] // self._tile[0]) * (self._film[1] // self._tile[1])
        offsets = parse_offsets(self._props["tile_offsets"], n, self._tile, (self._props["image_width"], 1 << 30))
        self._offsets = None if offsets is None else tuple(mi.UInt32(offsets[:, i].astype(np.uint32)) for i in (0, 1))
        self.rng = mi.PCG32()

    def seed(self, seed, wavefront_size):
        super().seed(seed, wavefront_size)
        w, h = self._tile
        lane = dr.arange(mi.UInt32, wavefront_size)
        spp = max(1, wavefront_size // (self._film[0] * self._film[1]))  # samples per pixel of this pass
        pixel, sample = lane // spp, lane % spp
        x, y = pixel % self._film[0], pixel // self._film[0]
        if self._offsets is None:
            local = ((y % h) * w + x % w) * spp + sample
        else:  # the pixel's index in the image
            tile = (y // h) * (self._film[0] // w) + x // w
            ix = dr.gather(mi.UInt32, self._offsets[0], tile) + x % w
            iy = dr.gather(mi.UInt32, self._offsets[1], tile) + y % h
            local = (iy * self._props["image_width"] + ix) * spp + sample
        seed_value = mi.UInt32(self._base_seed) + mi.UInt32(seed)
        dr.make_opaque(seed_value)  # a new seed reuses the compiled kernel
        v0, v1 = mi.sample_tea_32(seed_value, local)
        self.rng = mi.PCG32(wavefront_size)
        self.rng.seed(mi.UInt64(v0), mi.UInt64(v1))

    def next_1d(self, active=True):
        return self.rng.next_float32(active)

    def next_2d(self, active=True):
        u = self.rng.next_float32(active)
        return mi.Point2f(u, self.rng.next_float32(active))

    def schedule_state(self):
        dr.schedule(self.rng.state, self.rng.inc)

    def clone(self):
        props = mi.Properties("dr_mosaic_independent")
        for k, v in self._props.items():
            if k != "tile_offsets" or v:
                props[k] = v
        s = MosaicSampler(props)
        s.set_sample_count(self.sample_count())
        return s

    def fork(self):
        return self.clone()

    def to_string(self):
        return f"MosaicSampler[sample_count={self.sample_count()}, tile={self._tile}, film={self._film}]"


def parse_offsets(text: str, n: int, tile, image):
    """(n, 2) int array of the tiles' window offsets from ``"x y, x y, ..."`` (None when ``text`` is empty)."""
    if not text:
        return None
    try:
        off = np.array([[int(v) for v in pair.split()] for pair in text.split(",")], dtype=np.int64)
    except ValueError:
        raise ValueError(f"tile_offsets: expected 'x y' pairs of integers, comma-separated, got {text[:60]!r}") from None
    if off.shape != (n, 2):
        raise ValueError(f"tile_offsets: {len(off)} windows for {n} tiles")
    if off.min() < 0 or np.any(off + np.asarray(tile) > np.asarray(image)):
        raise ValueError(f"tile_offsets: a {tile[0]}x{tile[1]} window leaves the {image[0]}x{image[1]} image")
    return off


def format_offsets(offsets) -> str:
    """The ``tile_offsets`` string of an (n, 2) array of window offsets."""
    return ",".join(f"{int(x)} {int(y)}" for x, y in offsets)


def register():
    """Register ``dr_thinlens_mosaic`` and ``dr_mosaic_independent`` for the active Mitsuba variant."""
    mi.register_sensor("dr_thinlens_mosaic", lambda props: LensMosaicSensor(props))
    mi.register_sampler("dr_mosaic_independent", lambda props: MosaicSampler(props))
