#!/usr/bin/env python3
"""Compare dr_thinlens with Mitsuba's built-in thinlens: images, speed, derivatives, pinhole limit.

    python scripts/compare_builtin.py [SCENE ...] --out DIR [--width W --height H --spp N]
                                      [--focus-dist F --defocus-angle A] [--repeats R] [--tiny]

SCENE is an example name (tilted_plane, spheres, single_plane; default: all
three) or a Mitsuba XML file. For each scene, the built-in runs at
aperture_radius = focus_dist * tan(defocus_angle / 2), same film, pose, sampler
(independent) and integrator. Measured, all in this one process:

image agreement
    RMSE between dr_thinlens and the built-in at equal spp, each with its own
    seed, divided by the RMSE between two built-in renders with two further
    seeds (the built-in's own seed-to-seed noise): 1 means "as close as the
    built-in is to itself". For the concentric and rejection apertures. Also the
    largest difference at one common seed (concentric: the same samples).
forward time
    Median wall time of dr_thinlens / built-in at equal spp and sampler, over R
    alternating runs after warm-up (first runs compile kernels); the same for
    thinlens.jacobian against the built-in's own AD. Also the time of a render
    at a new lens value, as thinlens.render sets it (a literal in the kernel,
    so a compilation) and as an opaque value (the kernel is reused).
derivatives
    thinlens.jacobian (interior term, and with the edge term where the installed
    thinlens has one), the built-in's own AD through the C++ camera (gradients
    on focus_distance/aperture_radius, chain-ruled to per world unit / per
    degree) and central finite differences of the built-in with common random
    numbers (same seed, step --fd-step = 0.5% of each parameter). Relative L2 differences
    ||X - FD|| / ||FD|| on interior pixels and on occlusion-edge pixels (pixels
    whose pixel x lens footprint sees more than one surface); maps as PNG.
pinhole limit
    dr_thinlens at defocus_angle 0 against the built-in at its smallest aperture
    (aperture_radius 0, which Mitsuba clamps to machine epsilon): RMSE ratio as above.

Writes DIR/compare.csv (one row per scene), DIR/compare.md and
DIR/<scene>_derivatives.png, and prints the table.
"""
import argparse
import csv
import inspect
import math
import statistics
import sys
import time
from pathlib import Path

EXAMPLES = ("tilted_plane", "spheres", "single_plane")

COLUMNS = [
    "scene", "width", "height", "spp", "focus_dist", "defocus_angle", "aperture_radius",
    "same_seed_max_abs_diff", "image_rmse_ratio_concentric", "image_rmse_ratio_rejection",
    "builtin_seed_rmse",
    "forward_ms_dr_thinlens", "forward_ms_builtin", "forward_time_ratio", "forward_time_ratio_rejection",
    "jacobian_ms_dr_thinlens", "jacobian_ms_builtin_ad", "jacobian_time_ratio",
    "edge_pixel_fraction",
    "jac_vs_builtin_ad_rel_f", "jac_vs_builtin_ad_rel_a",
    "builtin_ad_vs_fd_interior_rel_f", "builtin_ad_vs_fd_interior_rel_a",
    "builtin_ad_vs_fd_edges_rel_f", "builtin_ad_vs_fd_edges_rel_a",
    "jac_edges_vs_fd_interior_rel_f", "jac_edges_vs_fd_interior_rel_a",
    "jac_edges_vs_fd_edges_rel_f", "jac_edges_vs_fd_edges_rel_a",
    "fd_halving_interior_rel_f", "fd_halving_interior_rel_a", "fd_halving_edges_rel_f", "fd_halving_edges_rel_a",
    "builtin_ad_vs_fd_edges_block_rel_f", "builtin_ad_vs_fd_edges_block_rel_a",
    "jac_edges_vs_fd_edges_block_rel_f", "jac_edges_vs_fd_edges_block_rel_a",
    "pinhole_rmse_ratio", "pinhole_same_seed_max_abs_diff",
    "new_lens_ms_literal", "new_lens_ms_opaque", "new_lens_literal_over_opaque",
]

DESCRIPTIONS = {
    "same_seed_max_abs_diff": "max |dr_thinlens - built-in| at one common seed (concentric)",
    "image_rmse_ratio_concentric": "RMSE(dr_thinlens, built-in) / RMSE(built-in, built-in), own seeds each",
    "image_rmse_ratio_rejection": "the same with the rejection aperture",
    "builtin_seed_rmse": "RMSE between two built-in renders (the denominator)",
    "forward_time_ratio": "median forward time dr_thinlens / built-in (concentric)",
    "forward_time_ratio_rejection": "the same, rejection aperture",
    "jacobian_time_ratio": "median time thinlens.jacobian / built-in AD (both lens parameters)",
    "edge_pixel_fraction": "fraction of pixels on occlusion edges",
    "jac_vs_builtin_ad_rel_f": "||J_interior - J_builtin_AD|| / ||J_builtin_AD||, d/d focus_dist, all pixels",
    "builtin_ad_vs_fd_interior_rel_f": "||J_builtin_AD - FD|| / ||FD||, interior pixels (FD also sees shadow-ray visibility changes, which no camera term models)",
    "builtin_ad_vs_fd_edges_rel_f": "the same on edge pixels",
    "jac_edges_vs_fd_interior_rel_f": "thinlens.jacobian with its edge term against FD, interior pixels",
    "jac_edges_vs_fd_edges_rel_f": "the same on edge pixels",
    "fd_halving_interior_rel_f": "the FD's own error: ||FD(h) - FD(h/2)|| / ||FD(h)||, interior pixels (large: FD noise from discontinuities, not AD error)",
    "fd_halving_edges_rel_f": "the same on edge pixels",
    "builtin_ad_vs_fd_edges_block_rel_f": "built-in AD against FD on edge pixels, summed over 8x8-pixel blocks (per-pixel noise averaged out)",
    "jac_edges_vs_fd_edges_block_rel_f": "the same for thinlens.jacobian with its edge term",
    "new_lens_ms_literal": "forward render at a new lens value through thinlens.render (set_lens stores the value as a literal: a new kernel)",
    "new_lens_ms_opaque": "the same with the value stored opaque (dr.opaque): the compiled kernel is reused",
    "new_lens_literal_over_opaque": "their ratio: the cost of recompiling per lens value",
    "pinhole_rmse_ratio": "defocus_angle 0 against built-in at aperture 0: RMSE ratio as above",
    "pinhole_same_seed_max_abs_diff": "max difference of those two at one common seed (the built-in still draws a lens sample, so later sample dimensions shift where the integrator uses them)",
}


def resolve_scene(name):
    from thinlens.scenes import example_path
    if name in EXAMPLES:
        return name, example_path(name)
    p = Path(name)
    if not p.is_file():
        raise SystemExit(f"error: scene {name!r}: neither an example ({', '.join(EXAMPLES)}) nor a file")
    return p.stem, p


def rmse(x, y, mask=None):
    import numpy as np
    d = (np.asarray(x, np.float64) - np.asarray(y, np.float64)) ** 2
    if mask is not None:
        d = d[mask]
    return float(np.sqrt(np.mean(d))) if d.size else float("nan")


def rel_l2(x, ref, mask):
    import numpy as np
    if not np.any(mask):
        return float("nan")
    num = np.linalg.norm((np.asarray(x, np.float64) - ref)[mask])
    den = np.linalg.norm(np.asarray(ref, np.float64)[mask])
    return float(num / den) if den > 0 else float("nan")


def block_sums(x, mask, k=8):
    """Sums of x over the mask's pixels in k x k blocks: (H//k, W//k, C), partial blocks dropped."""
    import numpy as np
    x = np.where(mask[..., None], np.asarray(x, np.float64), 0.0)
    h, w = (x.shape[0] // k) * k, (x.shape[1] // k) * k
    return x[:h, :w].reshape(h // k, k, w // k, k, -1).sum(axis=(1, 3))


def timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def alternate(fns, repeats, warmup=2):
    """Median seconds of each function, run alternately ``repeats`` times after ``warmup`` rounds."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times = [[] for _ in fns]
    for _ in range(repeats):
        for t, fn in zip(times, fns):
            t.append(timed(fn))
    return [statistics.median(t) for t in times]


def has_edges_keyword():
    import thinlens as tl
    return "edges" in inspect.signature(tl.jacobian).parameters


def compare_scene(label, path, args, out):
    import numpy as np
    import thinlens as tl
    from thinlens import baselines as B

    f, a, spp = args.focus_dist, args.defocus_angle, args.spp
    kw = dict(width=args.width, height=args.height, spp=spp)
    mk = lambda **k: B.make_scene(path, **{**dict(focus_dist=f, defocus_angle=a), **kw, **k})  # noqa: E731
    d_c = mk(camera="dr_thinlens", aperture="concentric")
    d_r = mk(camera="dr_thinlens", aperture="rejection")
    bi = mk(camera="thinlens")
    row = dict(scene=label, width=args.width, height=args.height, spp=spp, focus_dist=f, defocus_angle=a,
               aperture_radius=tl.defocus_radius(f, a))

    # images
    x = tl.render(d_c, spp=spp, seed=1)
    y = B.render_builtin(bi, spp=spp, seed=1)
    row["same_seed_max_abs_diff"] = float(np.abs(x - y).max())
    den = rmse(B.render_builtin(bi, spp=spp, seed=4), B.render_builtin(bi, spp=spp, seed=5))
    ref = B.render_builtin(bi, spp=spp, seed=3)
    row["builtin_seed_rmse"] = den
    row["image_rmse_ratio_concentric"] = rmse(tl.render(d_c, spp=spp, seed=2), ref) / den
    row["image_rmse_ratio_rejection"] = rmse(tl.render(d_r, spp=spp, seed=6), ref) / den

    # forward time: alternating, warm kernels, one seed per call (seeds are opaque: no recompilation)
    t_c, t_b, t_r = alternate([lambda: tl.render(d_c, spp=spp, seed=11),
                               lambda: B.render_builtin(bi, spp=spp, seed=11),
                               lambda: tl.render(d_r, spp=spp, seed=11)], args.repeats)
    row.update(forward_ms_dr_thinlens=1e3 * t_c, forward_ms_builtin=1e3 * t_b,
               forward_time_ratio=t_c / t_b, forward_time_ratio_rejection=t_r / t_b)

    # derivatives
    edges_kw = has_edges_keyword()
    interior = dict(edges=False) if edges_kw else {}
    seed = 7
    _, j_int = tl.jacobian(d_c, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, **interior)
    _, j_bi = B.builtin_jacobian(bi, focus_dist=f, defocus_angle=a, spp=spp, seed=seed)
    t_j, t_ja = alternate([lambda: tl.jacobian(d_c, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, **interior),
                           lambda: B.builtin_jacobian(bi, focus_dist=f, defocus_angle=a, spp=spp, seed=seed)],
                          max(2, args.repeats // 3), warmup=1)
    row.update(jacobian_ms_dr_thinlens=1e3 * t_j, jacobian_ms_builtin_ad=1e3 * t_ja, jacobian_time_ratio=t_j / t_ja)
    j_edge = None
    if edges_kw:
        _, j_edge = tl.jacobian(d_c, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, edges=True, method="ad")

    hf, ha = args.fd_step * f, args.fd_step * a
    def central(hf, ha):
        return np.stack([
            (B.render_builtin(bi, focus_dist=f + hf, defocus_angle=a, spp=spp, seed=seed).astype(np.float64)
             - B.render_builtin(bi, focus_dist=f - hf, defocus_angle=a, spp=spp, seed=seed)) / (2 * hf),
            (B.render_builtin(bi, focus_dist=f, defocus_angle=a + ha, spp=spp, seed=seed).astype(np.float64)
             - B.render_builtin(bi, focus_dist=f, defocus_angle=a - ha, spp=spp, seed=seed)) / (2 * ha)], axis=-1)
    fd = central(hf, ha)
    fd_half = central(hf / 2, ha / 2)
    B.set_builtin_lens(bi, f, a)
    edge = B.occlusion_edge_mask(d_c, lens_samples=64, seed=3, dilate=1)
    row["edge_pixel_fraction"] = float(edge.mean())
    all_px = np.ones_like(edge)
    for i, pn in enumerate("fa"):
        row[f"jac_vs_builtin_ad_rel_{pn}"] = rel_l2(j_int[..., i], j_bi[..., i], all_px)
        row[f"builtin_ad_vs_fd_interior_rel_{pn}"] = rel_l2(j_bi[..., i], fd[..., i], ~edge)
        row[f"builtin_ad_vs_fd_edges_rel_{pn}"] = rel_l2(j_bi[..., i], fd[..., i], edge)
        row[f"fd_halving_interior_rel_{pn}"] = rel_l2(fd_half[..., i], fd[..., i], ~edge)
        row[f"fd_halving_edges_rel_{pn}"] = rel_l2(fd_half[..., i], fd[..., i], edge)
        fd_blocks = block_sums(fd[..., i], edge)
        row[f"builtin_ad_vs_fd_edges_block_rel_{pn}"] = rel_l2(block_sums(j_bi[..., i], edge), fd_blocks,
                                                               np.ones(fd_blocks.shape[:2], bool))
        if j_edge is not None:
            row[f"jac_edges_vs_fd_interior_rel_{pn}"] = rel_l2(j_edge[..., i], fd[..., i], ~edge)
            row[f"jac_edges_vs_fd_edges_rel_{pn}"] = rel_l2(j_edge[..., i], fd[..., i], edge)
            row[f"jac_edges_vs_fd_edges_block_rel_{pn}"] = rel_l2(block_sums(j_edge[..., i], edge), fd_blocks,
                                                                  np.ones(fd_blocks.shape[:2], bool))
        else:
            for k in ("interior", "edges", "edges_block"):
                row[f"jac_edges_vs_fd_{k}_rel_{pn}"] = ""
    plot_derivatives(out / f"{label}_derivatives.png", label, j_bi, fd, j_edge, edge)

    # a new lens value: literal (as thinlens.set_lens stores it) against opaque
    row.update(new_lens_times(d_c, f, a, spp))

    # pinhole limit
    d0 = mk(camera="dr_thinlens", defocus_angle=0.0)
    b0 = mk(camera="thinlens", defocus_angle=0.0)
    den0 = rmse(B.render_builtin(b0, spp=spp, seed=4), B.render_builtin(b0, spp=spp, seed=5))
    row["pinhole_rmse_ratio"] = rmse(tl.render(d0, spp=spp, seed=2), B.render_builtin(b0, spp=spp, seed=3)) / den0
    row["pinhole_same_seed_max_abs_diff"] = float(np.abs(tl.render(d0, spp=spp, seed=1)
                                                         - B.render_builtin(b0, spp=spp, seed=1)).max())
    return row


def new_lens_times(scene, f, a, spp, n=3):
    """Median ms of a forward render at a never-seen lens value: via thinlens.render (literal), and with the
    value made opaque through mi.traverse. Values are random per run, so Dr.Jit's disk cache cannot hold them."""
    import random
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    import thinlens as tl
    rng = random.Random(int.from_bytes(__import__("os").urandom(8), "little"))
    fresh = lambda: f * (1.0 + 0.01 * rng.random())  # noqa: E731
    lit = [timed(lambda: tl.render(scene, focus_dist=fresh(), defocus_angle=a, spp=spp, seed=0)) for _ in range(n)]
    s = tl.sensor_of(scene)
    p = mi.traverse(s)

    def opaque_render():
        p["focus_dist"] = dr.opaque(mi.Float, fresh())
        p.update()
        with dr.suspend_grad():
            np.array(scene.integrator().render(scene, s, seed=0, spp=spp, develop=True, evaluate=True))
    opaque_render()  # the opaque kernel compiles once
    opq = [timed(opaque_render) for _ in range(n)]
    tl.set_lens(scene, focus_dist=f, defocus_angle=a)
    t_l, t_o = statistics.median(lit), statistics.median(opq)
    return dict(new_lens_ms_literal=1e3 * t_l, new_lens_ms_opaque=1e3 * t_o, new_lens_literal_over_opaque=t_l / t_o)


def plot_derivatives(path, label, j_bi, fd, j_edge, edge):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    cols = [("built-in AD (interior)", lambda i: j_bi[..., i].mean(-1)),
            ("finite differences", lambda i: fd[..., i].mean(-1)),
            ("|built-in AD - FD|", lambda i: np.abs(j_bi[..., i] - fd[..., i]).mean(-1))]
    if j_edge is not None:
        cols.append(("|thinlens (edges) - FD|", lambda i: np.abs(j_edge[..., i] - fd[..., i]).mean(-1)))
    cols.append(("occlusion-edge pixels", None))
    fig, axes = plt.subplots(2, len(cols), figsize=(2.3 * len(cols), 4.0), squeeze=False)
    for i, pname in enumerate(("d/d focus_dist", "d/d defocus_angle")):
        lim = float(np.percentile(np.abs(fd[..., i]), 99)) or 1.0
        for k, (title, fn) in enumerate(cols):
            ax = axes[i, k]
            if fn is None:
                ax.imshow(edge, cmap="gray")
            elif title.startswith("|"):
                ax.imshow(fn(i), cmap="magma", vmin=0, vmax=lim)
            else:
                ax.imshow(fn(i), cmap="RdBu_r", vmin=-lim, vmax=lim)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(title, fontsize=8)
            if k == 0:
                ax.set_ylabel(pname, fontsize=8)
    fig.suptitle(f"{label}: lens derivatives, built-in thinlens", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)
    from PIL import Image  # a 64-colour palette keeps the noisy maps small (< 200 KB for the docs)
    Image.open(path).convert("RGB").quantize(colors=64).save(path, optimize=True)


def fmt(v):
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        return f"{v:.4g}"
    return str(v) if v != "" else "n/a"


def markdown(rows, args, edges_kw):
    lines = ["# dr_thinlens against Mitsuba's built-in thinlens", "",
             f"Command: `python scripts/compare_builtin.py {' '.join(r['scene'] for r in rows)} "
             f"--width {args.width} --height {args.height} --spp {args.spp} --focus-dist {args.focus_dist} "
             f"--defocus-angle {args.defocus_angle} --fd-step {args.fd_step} --repeats {args.repeats} --out {args.out}`", "",
             f"thinlens.jacobian edge term installed: {'yes' if edges_kw else 'no'}.", "",
             "| quantity | " + " | ".join(r["scene"] for r in rows) + " | meaning |",
             "|---|" + "---|" * len(rows) + "---|"]
    for c in COLUMNS[1:]:
        desc = DESCRIPTIONS.get(c, DESCRIPTIONS.get(c[:-1] + "f", "") if c.endswith("_a") else "")
        if c.endswith("_a") and c[:-1] + "f" in DESCRIPTIONS:
            desc = desc.replace("focus_dist", "defocus_angle") + " (d/d defocus_angle)" \
                if "focus_dist" not in desc else desc.replace("focus_dist", "defocus_angle")
        lines.append(f"| {c} | " + " | ".join(fmt(r[c]) for r in rows) + f" | {desc} |")
    lines += ["", "Figures: " + ", ".join(f"`{r['scene']}_derivatives.png`" for r in rows), ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="*", help=f"example names ({', '.join(EXAMPLES)}) or XML files")
    ap.add_argument("--out", required=True, help="output directory (created)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--focus-dist", type=float, default=4.0)
    ap.add_argument("--defocus-angle", type=float, default=3.0)
    ap.add_argument("--fd-step", type=float, default=0.005, help="relative finite-difference step")
    ap.add_argument("--repeats", type=int, default=15, help="alternating timing runs")
    ap.add_argument("--tiny", action="store_true", help="32x24, 4 spp, 3 repeats: a smoke test")
    args = ap.parse_args(argv)
    if args.tiny:
        args.width, args.height, args.spp, args.repeats = 32, 24, 4, 3
    if args.width < 2 or args.height < 2 or args.spp < 1 or args.repeats < 1:
        raise SystemExit("error: width, height >= 2, spp, repeats >= 1")
    if not (args.focus_dist > 0 and 0 < args.defocus_angle < 180):
        raise SystemExit("error: --focus-dist must be > 0, --defocus-angle in (0, 180)")
    scenes = [resolve_scene(s) for s in (args.scenes or EXAMPLES)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    import thinlens  # noqa: F401  (selects the variant)
    rows = []
    for label, path in scenes:
        t = time.perf_counter()
        rows.append(compare_scene(label, path, args, out))
        print(f"[{label}] done in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    with open(out / "compare.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    md = markdown(rows, args, has_edges_keyword())
    (out / "compare.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
