"""Figures (matplotlib, imported only when a plot is asked for)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def _save(fig, path):
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part.png", dir=path.parent or ".")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, format="png")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def plot_fit(scene, target, result, path, spp=None, exposure="fit"):
    """Loss against iteration and time, the parameter path, and target | fit | residual.

    ``exposure="fit"``: the fit image is scaled by its per-channel gain to the target, as in the fit.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .imageio import linear_to_srgb
    from .render import render
    h = [e for e in result.history if e["kind"] != "corrected"]
    fit_img = render(scene, focus_dist=result.focus_dist, defocus_angle=result.defocus_angle,
                     spp=spp or 256, seed=12345)
    tgt = np.asarray(target, dtype=np.float64)
    if exposure == "fit":
        from .fitting import gains
        ok = np.isfinite(tgt).all(axis=-1, keepdims=True)
        fit_img = fit_img * gains(np.asarray(fit_img, dtype=np.float64), np.where(ok, tgt, 0.0), ok.astype(np.float64))
    tgt = tgt[..., :3]
    res = fit_img[..., :3] - tgt
    fig = plt.figure(figsize=(13, 7.5))
    gs = fig.add_gridspec(2, 3)
    ax = fig.add_subplot(gs[0, 0])
    ax.semilogy(range(len(h)), [max(e["loss"], 1e-300) for e in h], ".-", ms=3)
    ax.set_xlabel("renderer evaluation")
    ax.set_ylabel("mean squared residual")
    ax.set_title("loss against iteration")
    ax = fig.add_subplot(gs[0, 1])
    ax.semilogy([e["wall_time"] for e in h], [max(e["loss"], 1e-300) for e in h], ".-", ms=3)
    ax.set_xlabel("wall time (s)")
    ax.set_title("loss against time")
    ax = fig.add_subplot(gs[0, 2])
    blind = [e for e in result.history if e["stage"] == "blind"]
    if blind:
        ax.scatter([e["params"][0] for e in blind], [e["params"][1] for e in blind], s=8, c="0.7", label="blind grid")
    rest = [e for e in h if e["stage"] != "blind"]
    ax.plot([e["params"][0] for e in rest], [e["params"][1] for e in rest], ".-", ms=3, label="solver path")
    ax.errorbar([result.focus_dist], [result.defocus_angle], xerr=[min(result.focus_dist_stderr, 1e9)],
                yerr=[min(result.defocus_angle_stderr, 1e9)], fmt="o", color="C3", label="estimate ± stderr")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("focus_dist")
    ax.set_ylabel("defocus_angle (deg)")
    ax.legend(fontsize=7)
    ax.set_title("parameter path")
    lim = float(np.percentile(np.abs(res), 99.5)) or 1.0
    for k, (img, title) in enumerate([(linear_to_srgb(tgt), "target"), (linear_to_srgb(fit_img[..., :3]), "fit"),
                                      (0.5 + 0.5 * res.mean(-1) / lim, f"residual (±{lim:.3g})")]):
        ax = fig.add_subplot(gs[1, k])
        ax.imshow(np.clip(img, 0, 1), cmap="RdBu_r" if k == 2 else None, vmin=0, vmax=1)
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle(f"focus_dist = {result.focus_dist:.5g} ± {result.focus_dist_stderr:.2g}, "
                 f"defocus_angle = {result.defocus_angle:.5g} ± {result.defocus_angle_stderr:.2g} deg "
                 f"({result.renders} renders, {result.wall_time_s:.1f} s)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
