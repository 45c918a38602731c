"""Scenes unlike the bundled examples, for the fit suite (``scripts/bench/fit_suite.py``) and its quick tests.

Each case is a Mitsuba scene dict with a pinhole ``perspective`` camera, a
truth (focus_dist, defocus_angle) and what the fit should say: the target is
Mitsuba's own ``thinlens`` at that lens and a high spp. They cover path
tracing under a sky and sun and under an environment map, an interior lit by
an area light, subtle (sub-pixel) and huge blur, focus in front of and
behind everything, cylinders, cubes and smooth meshes, a non-square film
with ``fov_axis`` y, fov 20 and 70 degrees, and the near-pinhole and
single-plane cases the image does not determine.
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import mitsuba as mi
import numpy as np

from .benchmarks import builtin_target
from .imageio import read_image
from .render import load_scene
from .scenes import smooth_noise_texture


def _texture(seed: int, size: int = 128, scale: float = 1.0):
    t = smooth_noise_texture(size, seed).astype(np.float32)[..., :3]
    return {"type": "bitmap", "bitmap": mi.Bitmap(t * scale), "raw": True, "filter_type": "bilinear"}


def _diffuse(c):
    return {"type": "diffuse", "reflectance": c if isinstance(c, dict) else {"type": "rgb", "value": c}}


def _camera(origin, target, fov, w, h, spp, fov_axis="x"):
    return {"type": "perspective", "fov": fov, "fov_axis": fov_axis,
            "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=target, up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp}}


def _sky_envmap(w: int = 64, h: int = 32):
    """A sky with a horizon gradient and a soft sun spot, as an ``envmap``."""
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    sky = np.zeros((h, w, 3), np.float32)
    sky[:] = (0.4 + 0.8 * (1 - v)[:, None, None]) * np.array([0.55, 0.7, 1.0])
    sun = np.exp(-(((u[None] - 0.3) * 8) ** 2 + ((v[:, None] - 0.25) * 10) ** 2)) * 6
    sky += sun[..., None].astype(np.float32)
    return {"type": "envmap", "bitmap": mi.Bitmap(sky)}


def _write_ply(path, p, nrm, faces, uv=None):
    """Vertices p (n, 3) with normals nrm (or None: flat shading), texture coordinates uv (n, 2) or None, and
    triangles faces (m, 3), as a binary PLY. (A textured mesh needs uv: without them Mitsuba maps each
    triangle's barycentrics, the whole texture into every triangle.)"""
    cols = [np.asarray(p, np.float32)] + [np.asarray(x, np.float32) for x in (nrm, uv) if x is not None]
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if nrm is not None else []) + (["u", "v"] if uv is not None else [])
    cols = np.concatenate(cols, axis=1)
    props = "".join(f"property float {k}\n" for k in names)
    tri = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    tri["n"], tri["v"] = 3, faces
    with open(path, "wb") as fh:
        fh.write(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(cols)}\n{props}"
                 f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n".encode())
        fh.write(cols.astype("<f4").tobytes())
        fh.write(tri.tobytes())
    return str(path)


def _torus_ply(path, R=0.6, r=0.25, n=48, m=24):
    """A smooth-shaded torus (vertex normals) as a PLY."""
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a, b = 2 * np.pi * i / n, 2 * np.pi * j / m
    p = np.stack([(R + r * np.cos(b)) * np.cos(a), r * np.sin(b), (R + r * np.cos(b)) * np.sin(a)], -1).reshape(-1, 3)
    nrm = np.stack([np.cos(b) * np.cos(a), np.sin(b), np.cos(b) * np.sin(a)], -1).reshape(-1, 3)
    idx = lambda ii, jj: (ii % n) * m + (jj % m)  # noqa: E731
    faces = [(idx(ii, jj), idx(ii + 1, jj), idx(ii + 1, jj + 1)) for ii in range(n) for jj in range(m)]
    faces += [(idx(ii, jj), idx(ii + 1, jj + 1), idx(ii, jj + 1)) for ii in range(n) for jj in range(m)]
    return _write_ply(path, p, nrm, np.array(faces))


def icosphere(level: int):
    """A unit icosphere: (vertices (n, 3), triangles (m, 3)), 20 * 4^level triangles, vertices on the sphere."""
    g = (1 + 5 ** 0.5) / 2
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
         (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    verts = [np.array(x, float) / np.linalg.norm(x) for x in v]
    for _ in range(level):
        mid, out = {}, []

        def m(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                c = verts[a] + verts[b]
                verts.append(c / np.linalg.norm(c))
                mid[key] = len(verts) - 1
            return mid[key]
        for a, b, c in f:
            ab, bc, ca = m(a, b), m(b, c), m(c, a)
            out += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = out
    return np.array(verts), np.array(f)


def icosphere_ply(path, level=5):
    """:func:`icosphere` as a smooth-shaded PLY (vertex normals = positions; level 5: 20480 triangles)."""
    p, f = icosphere(level)
    return _write_ply(path, p, p, f)


def _grid_ply(path, n=250, seed=0, height=0.05):
    """A bumpy ground of 2 n^2 triangles over [-1, 1]^2 (y up), smooth-shaded, as a PLY (n = 250: 125k)."""
    x, z = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
    rng = np.random.default_rng(seed)
    y = sum(height / (k + 1) * np.sin(2 * np.pi * (k + 1) * (x * rng.normal() + z * rng.normal()) + rng.random() * 6)
            for k in range(4))
    p = np.stack([x, y, z], -1).reshape(-1, 3)
    gx, gz = np.gradient(y, x[:, 0], z[0], edge_order=2)
    nrm = np.stack([-gx, np.ones_like(y), -gz], -1).reshape(-1, 3)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a, b, c, d = i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    uv = np.stack([(x + 1) / 2, (z + 1) / 2], -1).reshape(-1, 2)
    return _write_ply(path, p, nrm, faces, uv)


def garden(w=160, h=120, spp=64, fov=45.0):
    """Three spheres (one textured) resting on a textured ground; path tracing under a sky and a sun."""
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 3},
            "sensor": _camera([0, 1.2, -0.5], [0, 0.6, 5], fov, w, h, spp),
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.6, 0.8]}},
            "sun": {"type": "directional", "direction": [0.4, -1, 0.6], "irradiance": {"type": "rgb", "value": 3.0}},
            "ground": {"type": "rectangle", "bsdf": _diffuse(_texture(1)),
                       "to_world": mi.ScalarTransform4f().translate([0, 0, 6]).rotate([1, 0, 0], -90).scale(8)},
            "a": {"type": "sphere", "center": [-1.1, 0.6, 3.6], "radius": 0.6, "bsdf": _diffuse(_texture(2))},
            "b": {"type": "sphere", "center": [0.5, 0.5, 5.0], "radius": 0.5, "bsdf": _diffuse([0.8, 0.3, 0.2])},
            "c": {"type": "sphere", "center": [1.6, 0.7, 7.5], "radius": 0.7, "bsdf": _diffuse([0.2, 0.6, 0.3])}}


def cover(w=160, h=90, spp=64):
    """The book's cover scene, smaller: spheres on a textured ground under an environment map, path traced
    (depth 4); fov 20 along y, a wide film.

    The book's ground is a sphere of radius 1000; a texture on it is stretched over the whole sphere
    and shows no detail near the camera (that scene's only blur signal was then a few silhouettes, and
    the fit rightly said ``undetermined``). Here the ground is a textured rectangle of 24 x 24 units.
    """
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 4},
            "sensor": _camera([13 * 0.6, 2 * 0.6, 3 * 0.6], [0, 0, 0], 20.0, w, h, spp, fov_axis="y"),
            "env": _sky_envmap(),
            "world": {"type": "rectangle", "bsdf": _diffuse(_texture(3)),
                      "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(12)},
            "big": {"type": "sphere", "center": [0, 1, 0], "radius": 1.0, "bsdf": _diffuse([0.4, 0.2, 0.1])},
            "mirror": {"type": "sphere", "center": [4, 1, 0], "radius": 1.0,
                       "bsdf": {"type": "roughconductor", "alpha": 0.1}},
            "glass": {"type": "sphere", "center": [-4, 1, 0], "radius": 1.0, "bsdf": _diffuse(_texture(4))},
            "small": {"type": "sphere", "center": [2.5, 0.3, 2.0], "radius": 0.3, "bsdf": _diffuse([0.9, 0.9, 0.2])}}


def interior(w=128, h=96, spp=64):
    """A Cornell-box-like room lit by an area light: a cube and a sphere, textured floor and back wall."""
    T = mi.ScalarTransform4f
    wall = lambda tf, c: {"type": "rectangle", "to_world": tf, "bsdf": _diffuse(c)}  # noqa: E731
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 6},
            "sensor": _camera([0, 1, -1.2], [0, 1, 3], 50.0, w, h, spp),
            "floor": wall(T().translate([0, 0, 1.5]).rotate([1, 0, 0], -90).scale(1.6), _texture(5)),
            "ceiling": wall(T().translate([0, 2, 1.5]).rotate([1, 0, 0], 90).scale(1.6), [0.7, 0.7, 0.7]),
            "back": wall(T().translate([0, 1, 3]).rotate([0, 1, 0], 180).scale(1.6), _texture(6)),
            "left": wall(T().translate([-1.2, 1, 1.5]).rotate([0, 1, 0], 90).scale(1.6), [0.7, 0.15, 0.1]),
            "right": wall(T().translate([1.2, 1, 1.5]).rotate([0, 1, 0], -90).scale(1.6), [0.1, 0.6, 0.15]),
            "light": {"type": "rectangle", "to_world": T().translate([0, 1.98, 1.6]).rotate([1, 0, 0], 90).scale(0.35),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 12.0}},
                      "bsdf": _diffuse([0.5, 0.5, 0.5])},
            "cube": {"type": "cube", "to_world": T().translate([-0.5, 0.35, 2.2]).rotate([0, 1, 0], 25).scale(0.35),
                     "bsdf": _diffuse([0.8, 0.8, 0.6])},
            "ball": {"type": "sphere", "center": [0.55, 0.35, 1.6], "radius": 0.35, "bsdf": _diffuse(_texture(7))}}


def shapes(w=160, h=120, spp=64, fov=40.0, ply_dir=None):
    """A cylinder, a smooth-shaded PLY torus, a cube and a textured sphere on a textured ground; direct
    lighting from a point light and a sky."""
    T = mi.ScalarTransform4f
    ply = _torus_ply(f"{ply_dir or tempfile.gettempdir()}/thinlens_suite_torus.ply")
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": _camera([0, 1.5, -1.0], [0, 0.5, 4], fov, w, h, spp),
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.4}},
            "lamp": {"type": "point", "position": [1, 4, 0], "intensity": {"type": "rgb", "value": 30.0}},
            "ground": {"type": "rectangle", "bsdf": _diffuse(_texture(8)),
                       "to_world": T().translate([0, 0, 5]).rotate([1, 0, 0], -90).scale(7)},
            "cyl": {"type": "cylinder", "p0": [-1.2, 0, 2.6], "p1": [-1.2, 1.4, 2.6], "radius": 0.3,
                    "bsdf": _diffuse(_texture(9))},
            "torus": {"type": "ply", "filename": ply, "bsdf": _diffuse([0.8, 0.5, 0.2]),
                      "to_world": T().translate([0.4, 0.3, 3.2]).rotate([1, 0, 0], 20)},
            "cube": {"type": "cube", "to_world": T().translate([1.5, 0.4, 5.0]).rotate([0, 1, 0], 30).scale(0.4),
                     "bsdf": _diffuse(_texture(10))},
            "ball": {"type": "sphere", "center": [-0.2, 0.5, 6.0], "radius": 0.5, "bsdf": _diffuse(_texture(11))}}


#: A Blender Cycles render and its Mitsuba description (``tests/data/cycles``: data, with the script that made it).
CYCLES = Path(__file__).resolve().parents[1] / "tests" / "data" / "cycles"


def cycles(w=96, h=72, spp=64):
    """Three meshed spheres over a two-tone ground, as Blender Cycles rendered them (``CYCLES/scene.xml``)."""
    if not (CYCLES / "scene.xml").exists():
        raise FileNotFoundError(f"suite: the Cycles case needs a checkout's {CYCLES}")
    return str(CYCLES / "scene.xml")


def wide(w=128, h=96, spp=64):
    """Cubes and spheres seen with a 70-degree fov; direct lighting."""
    d = shapes(w, h, spp, fov=70.0)
    for k in ("cyl", "torus"):
        d.pop(k)
    return d


def plane(w=96, h=72, spp=64):
    """A single fronto-parallel textured plane: only tan(angle/2)|1 - f/z| is determined."""
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": _camera([0, 0, 0], [0, 0, 1], 40.0, w, h, spp),
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
            "wall": {"type": "rectangle", "bsdf": _diffuse(_texture(12)),
                     "to_world": mi.ScalarTransform4f().translate([0, 0, 4]).rotate([0, 1, 0], 180).scale(3)}}


def slit(w=48, h=32, spp=32):
    """Sky seen through a vertical slit between two black occluders at depths 4 and 6 (``direct``): a wider
    aperture lets in more light, which a fitted exposure absorbs (docs/fit.md §8)."""
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": _camera([0, 0, 0], [0, 0, 1], 40.0, w, h, spp),
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
            "near": {"type": "rectangle", "bsdf": _diffuse(0.0), "to_world": T().translate([-1.2, 0, 4]) @ T().scale([1.2, 2, 1])},
            "far": {"type": "rectangle", "bsdf": _diffuse(0.0), "to_world": T().translate([2.0, 0, 6]) @ T().scale([2, 3, 1])}}


def shadow(w=128, h=96, spp=64):
    """Hard shadows are the image's only structure: an untextured ground under a point light, with a slatted
    blind out of view above it and a cube in view; direct lighting, no sky."""
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": _camera([0, 2.2, -1.5], [0, 0, 3.5], 40.0, w, h, spp),
         "lamp": {"type": "point", "position": [0.5, 6, 1.5], "intensity": {"type": "rgb", "value": 60.0}},
         "ground": {"type": "rectangle", "bsdf": _diffuse([0.7, 0.7, 0.7]),
                    "to_world": T().translate([0, 0, 4]).rotate([1, 0, 0], -90).scale(8)},
         "cube": {"type": "cube", "to_world": T().translate([-0.8, 0.3, 4.5]).rotate([0, 1, 0], 30).scale(0.3),
                  "bsdf": _diffuse([0.6, 0.6, 0.6])}}
    for k in range(5):  # slats above the view: their shadows cross the ground at depths 2..8
        d[f"slat{k}"] = {"type": "rectangle", "bsdf": _diffuse([0.5, 0.5, 0.5]),
                         "to_world": T().translate([0.3 * k - 0.6, 4.2, 2.8]).rotate([1, 0, 0], 90).scale([0.06, 2.5, 1])}
    return d


def meshes(w=320, h=240, spp=64, ply_dir=None):
    """Three smooth icospheres of 20k triangles (plain colours) and a 125k-triangle bumpy textured ground; path
    tracing (depth 2) under a sky and a sun."""
    T = mi.ScalarTransform4f
    tmp = ply_dir or tempfile.gettempdir()
    ball, ground = icosphere_ply(f"{tmp}/thinlens_suite_ico5.ply"), _grid_ply(f"{tmp}/thinlens_suite_grid250.ply")
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": 2},
         "sensor": _camera([0, 1.2, -0.5], [0, 0.6, 5], 45.0, w, h, spp),
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.6, 0.8]}},
         "sun": {"type": "directional", "direction": [0.4, -1, 0.6], "irradiance": {"type": "rgb", "value": 3.0}},
         "ground": {"type": "ply", "filename": ground, "bsdf": _diffuse(_texture(13)),
                    "to_world": T().translate([0, 0, 6]).scale([8, 1, 8])}}
    for k, (c, r) in enumerate((([-1.1, 0.6, 3.6], 0.6), ([0.5, 0.5, 5.0], 0.5), ([1.6, 0.7, 7.5], 0.7))):
        d[f"ball{k}"] = {"type": "ply", "filename": ball, "bsdf": _diffuse([0.8, 0.5 - 0.15 * k, 0.2 + 0.2 * k]),
                         "to_world": T().translate(c).scale(r)}
    return d


@dataclass(frozen=True)
class Case:
    """A suite case: a scene builder, its truth, and the status the fit should reach."""

    name: str
    build: object
    truth: tuple
    expect: str = "converged"     # or "undetermined"
    note: str = ""
    target_spp: int = 2048
    precision: float = 0.005      # the goal the fit is given (and held to)
    max_spp: int | None = None    # the goal's spp budget (None: the fit's, 16 x 64 = 1024)
    target_file: str | None = None    # another renderer's image instead of Mitsuba's thinlens
    target_filter: str | None = None  # that image's pixel filter, given to the fit ("estimate": not told)


CASES = (
    Case("garden_path", garden, (4.2, 2.5), note="path depth 3, sky + sun"),
    Case("garden_subtle", garden, (5.3, 0.55), note="blur under 1 px; goal 1.5%", precision=0.015),
    Case("garden_front", garden, (1.7, 1.2), note="focus in front of every object", target_spp=8192,
         max_spp=8192),
    Case("garden_behind", garden, (31.0, 0.9), note="focus behind every object", target_spp=8192, max_spp=8192),
    Case("cover_envmap", cover, (10.3, 0.6), note="envmap, path depth 4, fov_y 20, 160x90", target_spp=16384,
         max_spp=8192),
    Case("interior_area", interior, (2.6, 4.0), note="area light, path depth 6", target_spp=16384, max_spp=4096),
    Case("shapes_direct", shapes, (3.1, 3.0), note="cylinder, smooth torus, cube, sphere"),
    Case("shapes_huge", shapes, (0.9, 20.0), note="blur of tens of px", target_spp=8192, max_spp=8192),
    Case("wide70", wide, (2.3, 2.2), note="fov 70", target_spp=16384, max_spp=4096),
    Case("garden_macro", garden, (0.93, 9.0), note="macro: focus 0.93, 9 deg", target_spp=8192,
         max_spp=8192),
    Case("shadow_point", shadow, (3.5, 2.5), note="hard shadows of a point light carry the blur"),
    Case("pinhole", shapes, (3.3, 0.004), expect="undetermined", note="blur < 0.1 px: angle ~0, focus free"),
    Case("single_plane", plane, (2.9, 2.6), expect="undetermined", note="one depth"),
    Case("cycles_bh", cycles, (5.2, 2.2034122304127495), note="Blender Cycles, Blackman-Harris 1.5 px (given)",
         target_file=str(CYCLES / "target.exr"), target_filter="blackman-harris:1.5"),
    Case("cycles_unknown", cycles, (5.2, 2.2034122304127495), note="Blender Cycles, its filter not told (estimated)",
         target_file=str(CYCLES / "target.exr"), target_filter="estimate"),
)


def case(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise ValueError(f"case: unknown name {name!r}; expected one of {', '.join(c.name for c in CASES)}")


def scene_and_target(c: Case, *, scale: int = 1, spp: int = 64, target_spp=None, seed: int = 1234):
    """(scene with dr_thinlens, target, max blur in px) of a case: the target is Mitsuba's thinlens at the
    truth, or the case's image from another renderer (its own size: ``scale`` must be 1).

    ``scale`` divides the film's size (quick tests).
    """
    from .fitting.scene import _max_blur_px, scene_depths  # the fit's modules import JAX
    if c.target_file is not None:
        if scale != 1:
            raise ValueError(f"suite: case {c.name} has a fixed target image; scale must be 1, not {scale}")
        scene = load_scene(c.build(), focus_dist=c.truth[0], defocus_angle=c.truth[1], spp=spp)
        target = read_image(c.target_file).astype(np.float32)[..., :3]
    else:
        d = c.build()
        film = d["sensor"]["film"]
        film["width"], film["height"] = film["width"] // scale, film["height"] // scale
        d["sensor"]["sampler"]["sample_count"] = spp
        scene = load_scene(d, focus_dist=c.truth[0], defocus_angle=c.truth[1])
        target = builtin_target(scene, spp=target_spp or c.target_spp, seed=seed)
    return scene, target, _max_blur_px(scene, c.truth, scene_depths(scene))


def errors(result, truth):
    """(relative error, error / stderr) per parameter."""
    est = (result.focus_dist, result.defocus_angle)
    se = (result.focus_dist_stderr, result.defocus_angle_stderr)
    rel = [e / t - 1 for e, t in zip(est, truth)]
    z = [(e - t) / s if s > 0 and math.isfinite(s) else math.nan for e, t, s in zip(est, truth, se)]
    return rel, z


def verdict(c: Case, result, precision: float | None = None) -> str:
    """The suite's pass rule for one case: 'pass' or why not."""
    precision = c.precision if precision is None else precision
    rel, z = errors(result, c.truth)
    se = (result.focus_dist_stderr / result.focus_dist, result.defocus_angle_stderr / result.defocus_angle)
    if c.expect == "undetermined":
        return "pass" if result.status == "undetermined" else f"status {result.status}, expected undetermined"
    if result.status != "converged":
        return f"status {result.status}"
    far = [abs(r) > max(0.005, 3 * abs(r / zz) if zz else 0) for r, zz in zip(rel, z)]
    if any(abs(zz) > 4 for zz in z):
        return "converged beyond 4 stderr"
    if any(far):
        return "error beyond max(0.5%, 3 stderr)"
    if any(s > precision for s in se):
        return "stderr beyond the precision goal"
    return "pass"
