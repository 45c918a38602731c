"""fit_sequence: a shot's frames, each fit started from its neighbour's estimate.

A rack focus moves focus_dist a little from frame to frame, so the previous
frame's estimate is a start a few renders from the answer, where the blind
search costs about a hundred (spheres at 48x36: 5 renders and 1.1 s warm
against 101 renders and 4.4 s blind). The shot is cut into contiguous
chunks that run in parallel on Ray's workers; within a chunk the frames go
in order, and each chunk's first frame starts blind (or from ``init``).

Fallback (:func:`choose`): the warm-started fit is kept when its status is
``converged`` and its final loss is at most ``loss_ratio`` times the
neighbour's. Otherwise the frame is fitted again blind and the better of the
two is kept: converged first, then the lower final loss.

The loss compared is ``FitResult.loss``: the noise-corrected loss
mean((I_a - T)(I_b - T)) of the final stage's last pair of independent
renders, whose expectation carries no Monte Carlo variance term, so fits at
different spp or apertures compare by their misfit alone. A warm start that slid into the
twin solution on the other side of a depth, or stopped early, fits worse
than its neighbour did and is caught by it; ``loss_ratio`` leaves room for
the frames' own differences (more blur, more or less texture in focus).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SequencePolicy:
    """``loss_ratio``: a warm start is kept when its final loss <= loss_ratio x the neighbour's (>= 1)."""

    loss_ratio: float = 1.5

    def __post_init__(self):
        if not (isinstance(self.loss_ratio, (int, float)) and self.loss_ratio >= 1 and math.isfinite(self.loss_ratio)):
            raise ValueError(f"loss_ratio must be a finite number >= 1, got {self.loss_ratio!r}")


@dataclass(frozen=True)
class FrameResult:
    """One frame: the kept fit's estimate and status, how it started, and what the frame cost in all."""

    index: int
    target: str
    status: str
    focus_dist: float | None = None
    focus_dist_stderr: float | None = None
    defocus_angle: float | None = None
    defocus_angle_stderr: float | None = None
    start: str = ""  # blind | warm | warm>blind (fell back, blind kept) | warm>warm (fell back, warm still better)
    loss: float | None = None
    renders: int = 0  # both fits' where it fell back
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    worker: str = ""
    error: str = ""
    result: dict | None = None  # the kept FitResult as a dict (history included)


@dataclass(frozen=True)
class SequenceResult:
    frames: tuple
    out_dir: Path | None
    plot: Path | None
    wall_s: float

    @property
    def focus_dist(self) -> np.ndarray:
        return np.array([np.nan if f.focus_dist is None else f.focus_dist for f in self.frames])

    @property
    def defocus_angle(self) -> np.ndarray:
        return np.array([np.nan if f.defocus_angle is None else f.defocus_angle for f in self.frames])


def final_loss(result) -> float:
    """The fit's noise-corrected loss at its estimate (``FitResult.loss``: the final pair's); inf where there is none."""
    loss = result.loss if hasattr(result, "loss") else result.get("loss")
    return float(loss) if loss is not None and math.isfinite(loss) else math.inf


def _status(result) -> str:
    from .worker import fit_status
    return fit_status(result)


def warm_ok(warm, neighbour_loss: float | None, policy: SequencePolicy) -> bool:
    """Keep the warm-started fit: converged, and not worse than its neighbour by more than loss_ratio."""
    if _status(warm) != "converged":
        return False
    return neighbour_loss is None or final_loss(warm) <= policy.loss_ratio * neighbour_loss


def choose(warm, blind):
    """The better of a frame's two fits: converged first, then the lower final loss. Returns (fit, "warm"|"blind")."""
    kw, kb = (_status(warm) != "converged", final_loss(warm)), (_status(blind) != "converged", final_loss(blind))
    return (blind, "blind") if kb < kw else (warm, "warm")


def fit_chunk(fit, frames, init, policy: SequencePolicy, fit_kwargs: dict) -> list[dict]:
    """Fit ``frames`` [(index, target path)] in order, each from the one before (the first from ``init``).

    ``fit(target, **kw)`` fits one image against the chunk's scene. A frame
    that raises is recorded with its error; the next starts from the last
    frame that had an estimate.
    """
    from thinlens.imageio import read_image
    out, start_at, neighbour_loss = [], (tuple(init) if init is not None else None), None
    for index, path in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        rec = {"index": int(index), "target": str(path)}
        try:
            target = read_image(path)
            if start_at is None:
                kept = fit(target, init=None, **fit_kwargs)
                start, renders = "blind", kept.renders
            else:
                warm = fit(target, init=start_at, **fit_kwargs)
                kept, start, renders = warm, "warm", warm.renders
                if not warm_ok(warm, neighbour_loss, policy):
                    blind = fit(target, init=None, **fit_kwargs)
                    kept, which = choose(warm, blind)
                    start, renders = f"warm>{which}", renders + blind.renders
            rec.update(status=_status(kept), focus_dist=kept.focus_dist, focus_dist_stderr=kept.focus_dist_stderr,
                       defocus_angle=kept.defocus_angle, defocus_angle_stderr=kept.defocus_angle_stderr,
                       start=start, loss=final_loss(kept), renders=int(renders), result=kept.to_dict())
            start_at, neighbour_loss = (kept.focus_dist, kept.defocus_angle), final_loss(kept)
        except Exception as e:
            from .worker import error_text
            rec.update(status="error", error=error_text(e), traceback=traceback.format_exc())
        rec.update(seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)
        out.append(rec)
    return out


def split(n: int, chunks: int) -> list[list[int]]:
    """0..n-1 in ``chunks`` contiguous pieces of near-equal length (none empty)."""
    chunks = max(1, min(chunks, n))
    return [list(map(int, c)) for c in np.array_split(np.arange(n), chunks)]


def fit_sequence(scene_path, frames, out_dir=None, *, chunks=None, init=None, defines=None,
                 policy: SequencePolicy | None = None, address=None, workers=None, max_retries=None,
                 engine=None, progress=True, plot=True, **fit_kwargs) -> SequenceResult:
    """Fit a shot: ``frames`` (target image paths, in order) against one scene.

    ``scene_path``: the scene XML (``defines``: its ``$NAME`` values);
    ``chunks``: pieces run in parallel (default: one per worker); ``init``:
    where each chunk's first frame starts (None: the blind search);
    ``policy``: :class:`SequencePolicy` (the warm start's fallback rule);
    ``address``/``workers``/``max_retries``/``engine``: as for
    :func:`thinlens.batch.fit_many`; ``fit_kwargs``: passed to every fit.
    With ``out_dir``: ``frames/NNNN.json`` (each kept FitResult),
    ``sequence.csv`` and ``sequence.jsonl`` (one row a frame) and, unless
    ``plot=False``, ``sequence.png`` (focus_dist and defocus_angle against
    frame, with error bars; ``plot`` may also be the figure's path).
    A chunk is one Ray task: a worker killed mid-chunk reruns that chunk.
    Returns a :class:`SequenceResult`; raises ValueError on bad input first.
    """
    from tqdm import tqdm
    from .engine import EngineConfig, pool, session
    from .jobs import Job, _init
    from .many import check_fit_kwargs
    from .store import write_json_atomic
    t0 = time.perf_counter()
    frames = [str(f) for f in frames]
    if not frames:
        raise ValueError("frames: empty")
    if not Path(scene_path).is_file():
        raise ValueError(f"scene {str(scene_path)!r}: no such file")
    if chunks is not None and (not isinstance(chunks, int) or chunks < 1):
        raise ValueError(f"chunks must be a positive integer, got {chunks!r}")
    init = _init(init, "init") if init is not None else None
    defines = tuple(sorted((str(k), str(v)) for k, v in (defines or {}).items()))
    policy = policy or SequencePolicy()
    fit_kwargs = check_fit_kwargs(fit_kwargs, [Job(id="f", scene=str(scene_path), target=frames[0])])
    engine = engine or EngineConfig()
    over = {k: v for k, v in dict(address=address, workers=workers, max_retries=max_retries).items() if v is not None}
    engine = dataclasses.replace(engine, **over)
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None:
        (out_dir / "frames").mkdir(parents=True, exist_ok=True)

    records = {}
    bar = tqdm(total=len(frames), unit="frame", desc="fit_sequence", disable=not progress, dynamic_ncols=True)
    try:
        with session(engine):
            workers_pool, width = pool(engine, chunks or len(frames))
            pieces = [[(i, frames[i]) for i in piece] for piece in split(len(frames), chunks or width)]
            for piece, value in workers_pool.map_unordered(
                    "run_chunk", pieces,
                    lambda p: (str(scene_path), defines, p, init, policy, fit_kwargs), width):
                if not isinstance(value, list):  # the chunk's worker died past its retries
                    from .worker import error_text
                    value = [{"index": i, "target": t, "status": "error", "error": f"worker lost: {error_text(value)}",
                              "seconds": 0.0} for i, t in piece]
                for rec in value:
                    records[rec["index"]] = rec
                bar.update(len(value))
    finally:
        bar.close()
    names = {f.name for f in dataclasses.fields(FrameResult)}
    results = tuple(FrameResult(**{k: v for k, v in records[i].items() if k in names}) for i in range(len(frames)))
    plot_path = None
    if out_dir is not None:
        for f in results:
            if f.result is not None:
                write_json_atomic(out_dir / "frames" / f"{f.index:04d}.json", f.result)
        rows = [{k: v for k, v in dataclasses.asdict(f).items() if k != "result"} for f in results]
        _write_rows(out_dir, rows)
    if plot:
        target = Path(plot) if not isinstance(plot, bool) else (out_dir / "sequence.png" if out_dir else None)
        if target is not None:
            plot_path = plot_sequence(results, target)
    return SequenceResult(frames=results, out_dir=out_dir, plot=plot_path, wall_s=time.perf_counter() - t0)


def _write_rows(out_dir: Path, rows: list[dict]) -> None:
    import csv
    import io
    from .store import _write_text_atomic
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    _write_text_atomic(out_dir / "sequence.csv", buf.getvalue())
    _write_text_atomic(out_dir / "sequence.jsonl", "".join(json.dumps(r) + "\n" for r in rows))


def plot_sequence(frames, path) -> Path:
    """focus_dist and defocus_angle against frame, ± one stderr; hollow markers for frames that fell back."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from thinlens.plots import _save
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ok = [f for f in frames if f.focus_dist is not None]
    for ax, name, unit in zip(axes, ("focus_dist", "defocus_angle"), ("scene units", "degrees")):
        for kind, style in (("warm", dict(fmt="o", color="C0", label="warm start")),
                            ("blind", dict(fmt="s", color="C1", label="blind search")),
                            ("fell back", dict(fmt="D", color="C3", mfc="none", label="warm start fell back"))):
            sel = [f for f in ok if (f.start.startswith("warm>") if kind == "fell back" else f.start == kind)]
            if not sel:
                continue
            se = [getattr(f, name + "_stderr") for f in sel]
            se = [s if s is not None and math.isfinite(s) else 0.0 for s in se]
            ax.errorbar([f.index for f in sel], [getattr(f, name) for f in sel], yerr=se, capsize=3, ms=4,
                        lw=0, elinewidth=1, **style)
        bad = [f.index for f in frames if f.status != "converged"]
        for i in bad:
            ax.axvline(i, color="0.8", lw=4, zorder=0)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[0].set_title("fit_sequence: estimate ± 1 stderr per frame (grey: not converged)")
    axes[-1].set_xlabel("frame")
    from matplotlib.ticker import MaxNLocator
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    path = Path(path)
    _save(fig, path)
    plt.close(fig)
    return path
