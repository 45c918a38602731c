#!/usr/bin/env python3
"""Render the Cycles target of tests/data/cycles: three spheres over a checker ground, thin lens, default filter.

Run with a Python that has Blender as a module (not a project dependency):

    python3 -m venv /work/bpyenv && /work/bpyenv/bin/pip install 'bpy==4.2.*'
    /work/bpyenv/bin/python tests/data/cycles/make_target.py [--samples 1024] [--filter blackman-harris]

Writes, next to this script:

- ``spheres_*.ply``, ``ground_light.ply``, ``ground_dark.ply``: the scene's meshes
  (world coordinates, Blender's Z up, metres), written from the same vertex
  arrays that the Blender meshes are built from, so that ``scene.xml`` (Mitsuba)
  has exactly the same geometry;
- ``scene.xml``: the same scene for Mitsuba (``perspective`` camera; load it
  with ``thinlens.load_scene`` to get the dr_thinlens);
- ``target.exr``: the Cycles render, float32 linear Rec.709 RGB, 96x72;
- ``target.json``: the truth in Blender terms and in thinlens terms, the camera
  and the render settings.

The scene is emission only, so that the two renderers' images depend on
geometry, camera, lens and pixel filter alone (no light transport to match):
every surface is a flat-coloured emitter with no BSDF (Cycles: an Emission
shader, strength 1; Mitsuba: an ``area`` emitter on a black ``diffuse``), the
world a constant colour, and Cycles traces no bounce.

Camera: 50 mm lens, 36 mm sensor (fit horizontal), focused at 5.2 m at
f/0.25 (aperture radius 0.1 m; a wide aperture, so that defocus spans pixels
at 96x72), Cycles' default pixel filter Blackman-Harris 1.5 px,
no adaptive sampling, no denoising, seed 0 (4096 samples by default).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]

WIDTH, HEIGHT = 96, 72
LENS_MM, SENSOR_WIDTH_MM = 50.0, 36.0
FOCUS_M, FSTOP = 5.2, 0.25
#: Blender camera pose: location (m) and XYZ Euler rotation (degrees); 80 deg about X looks along +Y, 10 deg down.
CAM_LOCATION = (0.0, -5.0, 1.3)
CAM_ROTATION_DEG = (80.0, 0.0, 0.0)
BACKGROUND = (0.30, 0.45, 0.70)
#: (name, centre (m), radius (m), emitted colour): distances ~3.6, 5.3 and 8.5 m from the camera
SPHERES = (("spheres_near", (-0.9, -1.5, 0.55), 0.55, (0.90, 0.20, 0.10)),
           ("spheres_mid", (0.25, 0.2, 0.65), 0.65, (0.10, 0.80, 0.20)),
           ("spheres_far", (1.6, 3.3, 0.9), 0.9, (0.20, 0.30, 0.90)))
GROUND = (("ground_light", (0.80, 0.78, 0.70)), ("ground_dark", (0.12, 0.10, 0.08)))
CHECKER_M = 0.6  # checker square size
GROUND_X, GROUND_Y = (-4.2, 4.2), (-3.0, 9.0)


# --------------------------------------------------------------------------
# Geometry (numpy): the same arrays go to Blender and to the PLY files
# --------------------------------------------------------------------------

def uv_sphere(centre, radius, n_lon=64, n_lat=32):
    """Vertices (V, 3) and counter-clockwise-outward triangles (F, 3) of a latitude-longitude sphere."""
    lat = np.linspace(0.0, math.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2 * math.pi, n_lon, endpoint=False)
    ring = np.stack([np.outer(np.sin(lat), np.cos(lon)), np.outer(np.sin(lat), np.sin(lon)),
                     np.outer(np.cos(lat), np.ones_like(lon))], axis=-1).reshape(-1, 3)
    V = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius + np.asarray(centre)
    top, bottom = 0, len(V) - 1
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    F = [(top, idx(0, j), idx(0, j + 1)) for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            F += [(a, c, d), (a, d, b)]
    F += [(idx(n_lat - 2, j), bottom, idx(n_lat - 2, j + 1)) for j in range(n_lon)]
    return V.astype(np.float64), np.array(F, dtype=np.int32)


def checker(parity):
    """Squares of one colour of the ground checker (z = 0, normal +z): vertices and triangles."""
    xs = np.arange(GROUND_X[0], GROUND_X[1] - 1e-9, CHECKER_M)
    ys = np.arange(GROUND_Y[0], GROUND_Y[1] - 1e-9, CHECKER_M)
    V, F = [], []
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            if (i + j) % 2 != parity:
                continue
            k = len(V)
            V += [(x, y, 0), (x + CHECKER_M, y, 0), (x + CHECKER_M, y + CHECKER_M, 0), (x, y + CHECKER_M, 0)]
            F += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
    return np.array(V, dtype=np.float64), np.array(F, dtype=np.int32)


def write_ply(path: Path, V: np.ndarray, F: np.ndarray):
    """Binary little-endian PLY: float32 x, y, z; uchar-counted int32 vertex_indices."""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    faces = b"".join(struct.pack("<B3i", 3, *map(int, f)) for f in F)
    path.write_bytes(head + V.astype("<f4").tobytes() + faces)


def meshes():
    out = [(name, *uv_sphere(c, r), col) for name, c, r, col in SPHERES]
    out += [(name, *checker(parity), col) for parity, (name, col) in enumerate(GROUND)]
    return out


# --------------------------------------------------------------------------
# The truth in thinlens terms (thinlens.lensterms, loaded by path: no Mitsuba here)
# --------------------------------------------------------------------------

def lensterms():
    spec = importlib.util.spec_from_file_location("lensterms", ROOT / "thinlens" / "lensterms.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["lensterms"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def write_scene_xml(path: Path):
    """The same scene for Mitsuba: the PLY meshes as area emitters on a black BSDF, a constant world.

    Mitsuba's camera looks down +z with +y up and +x to the image's left;
    Blender's looks down -z with +y up and +x to the right: to_world =
    matrix_world @ diag(-1, 1, -1, 1). World coordinates are Blender's (z up, m).
    """
    m = camera_to_world() @ np.diag([-1.0, 1.0, -1.0, 1.0])
    lt = lensterms()
    rgb = lambda c: ", ".join(f"{v:g}" for v in c)  # noqa: E731
    shapes = "".join(f"""
    <shape type="ply" id="{name}">
        <string name="filename" value="{name}.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="{rgb(col)}"/></emitter>
    </shape>""" for name, _, _, col in meshes())
    path.write_text(f"""<!-- Written by make_target.py: the Cycles target's scene for Mitsuba (emission only). -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="{WIDTH}"/>
    <default name="height" value="{HEIGHT}"/>
    <integrator type="path"><integer name="max_depth" value="1"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{lt.horizontal_fov(LENS_MM, SENSOR_WIDTH_MM):.10g}"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.05"/>
        <float name="far_clip" value="1000"/>
        <transform name="to_world">
            <matrix value="{' '.join(f'{v:.10g}' for v in m.ravel())}"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="{rgb(BACKGROUND)}"/></emitter>{shapes}
</scene>
""")


def camera_to_world() -> np.ndarray:
    """Blender's camera matrix_world (4x4): XYZ Euler rotation, then translation."""
    rx, ry, rz = (math.radians(a) for a in CAM_ROTATION_DEG)
    X = np.array([[1, 0, 0], [0, math.cos(rx), -math.sin(rx)], [0, math.sin(rx), math.cos(rx)]])
    Y = np.array([[math.cos(ry), 0, math.sin(ry)], [0, 1, 0], [-math.sin(ry), 0, math.cos(ry)]])
    Z = np.array([[math.cos(rz), -math.sin(rz), 0], [math.sin(rz), math.cos(rz), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = Z @ Y @ X
    m[:3, 3] = CAM_LOCATION
    return m


# --------------------------------------------------------------------------
# Blender
# --------------------------------------------------------------------------

def emission_material(bpy, name, colour):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*colour, 1.0)
    em.inputs["Strength"].default_value = 1.0
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def build_and_render(samples: int, pixel_filter: str, filter_width: float, out_exr: Path, seed: int = 0):
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 1.0

    for name, V, F, colour in meshes():
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata(V.tolist(), [], F.tolist())
        mesh.update()
        obj = bpy.data.objects.new(name, mesh)
        obj.data.materials.append(emission_material(bpy, name, colour))
        scene.collection.objects.link(obj)

    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*BACKGROUND, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world

    cam_data = bpy.data.cameras.new("camera")
    cam_data.type = "PERSP"
    cam_data.lens_unit = "MILLIMETERS"
    cam_data.lens = LENS_MM
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = SENSOR_WIDTH_MM
    cam_data.clip_start, cam_data.clip_end = 0.05, 1000.0
    cam_data.dof.use_dof = True
    cam_data.dof.focus_distance = FOCUS_M
    cam_data.dof.aperture_fstop = FSTOP
    cam_data.dof.aperture_blades = 0
    cam_data.dof.aperture_ratio = 1.0
    cam = bpy.data.objects.new("camera", cam_data)
    cam.location = CAM_LOCATION
    cam.rotation_mode = "XYZ"
    cam.rotation_euler = tuple(math.radians(a) for a in CAM_ROTATION_DEG)
    scene.collection.objects.link(cam)
    scene.camera = cam

    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y, r.resolution_percentage = WIDTH, HEIGHT, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.film_transparent = False
    r.threads_mode, r.threads = "FIXED", 2
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.image_settings.color_mode = "RGB"
    r.image_settings.exr_codec = "ZIP"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    c = scene.cycles
    c.device = "CPU"
    c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.seed = seed
    c.max_bounces = 0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.pixel_filter_type = pixel_filter
    c.filter_width = filter_width
    r.filepath = str(out_exr)
    bpy.ops.render.render(write_still=True)
    return cam.matrix_world


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--filter", default="BLACKMAN_HARRIS", choices=("BLACKMAN_HARRIS", "GAUSSIAN", "BOX"))
    ap.add_argument("--filter-width", type=float, default=1.5, help="Cycles' filter_width, px (default 1.5)")
    ap.add_argument("--seed", type=int, default=0, help="Cycles' seed")
    ap.add_argument("--out", default=str(HERE / "target.exr"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    for name, V, F, _ in meshes():
        write_ply(HERE / f"{name}.ply", V, F)
    write_scene_xml(HERE / "scene.xml")
    mw = np.array(build_and_render(args.samples, args.filter, args.filter_width, out, args.seed))
    if not np.allclose(mw, camera_to_world(), atol=1e-6):
        raise SystemExit(f"camera matrix differs from camera_to_world():\n{mw}")
    lt = lensterms()
    f, a = lt.lens_from_blender(FOCUS_M, FSTOP, lens_mm=LENS_MM)
    spec = {"blackman_harris": f"blackman-harris:{args.filter_width:g}",
            "gaussian": f"cycles-gaussian:{args.filter_width:g}", "box": f"box:{args.filter_width:g}"}
    truth = {
        "renderer": "Blender Cycles (bpy module)",
        "blender": {"dof.focus_distance": FOCUS_M, "aperture_fstop": FSTOP, "lens": LENS_MM,
                    "sensor_width": SENSOR_WIDTH_MM, "sensor_fit": "HORIZONTAL", "aperture_blades": 0},
        "thinlens": {"focus_dist": f, "defocus_angle": a, "aperture_radius": lt.aperture_radius(f, a),
                     "fov_x_deg": lt.horizontal_fov(LENS_MM, SENSOR_WIDTH_MM)},
        "pixel_filter": {"cycles": args.filter, "filter_width_px": args.filter_width,
                         "thinlens_spec": spec[args.filter.lower()]},
        "camera_to_world_blender": mw.tolist(),
        "resolution": [WIDTH, HEIGHT],
        "samples": args.samples, "seed": args.seed, "max_bounces": 0,
    }
    try:
        import bpy
        truth["blender_version"] = bpy.app.version_string
    except ImportError:  # pragma: no cover
        pass
    (out.with_suffix(".json")).write_text(json.dumps(truth, indent=1))
    print(f"wrote {out} ({out.stat().st_size} bytes) and {out.with_suffix('.json').name}: "
          f"focus_dist {f:.6g}, defocus_angle {a:.6g} deg")


if __name__ == "__main__":
    main()
