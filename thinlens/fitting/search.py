"""The fit's global stage: the lens's basin, found at full resolution where the image has structure.

The data's way:

1. **Windows.** The target is cut into cells of ``window`` pixels; the cells
   with the most structure (the target's squared gradient), taken in turn from
   every band of depth, make up ``window_fraction`` of the film. A blur of a
   fraction of a pixel shows there at full resolution, and a few depths tell
   the truth from its twin (one depth constrains only tan(angle/2)|1 - f/z|).
2. **Grid.** Lenses over the scaled inverse focus s and v = log tan(angle/2)
   (see ``thinlens.fitting.Coords``), rendered in the windows only
   (:func:`thinlens.render.render_windows`: one launch, the pixels of full
   renders), twice with independent seeds. Each lens is scored by the
   noise-corrected loss mean((I_a - T)(I_b - T)), whose expectation
   |E I - T|^2 has no variance term: the render's noise, which grows with
   the aperture, cannot prefer the smallest blur.
3. **Racing.** A lens is out once its loss exceeds the best's by ``z``
   Monte Carlo standard errors of their difference (common random numbers:
   the difference is far less noisy than either loss). While lenses beyond
   the best's grid neighbours are still in, they are rendered again at four
   times the samples (fresh seeds), up to ``max_spp``: a noisy scene (path
   tracing, area lights) gets samples, a clean one does not.
4. **Zoom.** Around each start, a finer grid at half the spacing, then at a
   quarter (``zoom_rounds``), every start's in one launch; a start whose best
   point is ``z`` standard errors worse than the best start's is not zoomed
   further (it is still handed on: the refinement, at full resolution, decides).

The starts go to the full-resolution refinement of ``thinlens.fitting``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera import film_size, pinhole_depths
from .level import gains
from .run import _seeds
from .uncertainty import pair_variance


@dataclass(frozen=True)
class SearchConfig:
    """Settings of the global stage; each trades cost against what it can see.

    ``grid_shape``: focus rows x aperture columns. Focus spans 0.5x the
    nearest to 30x the farthest depth (linear in inverse focus), tan(angle/2)
    0.15 pixel to 0.9 (geometric). A finer grid costs renders, a coarser one
    leans on the zoom.
    ``window``: cell side, pixels (halved on films under 64 px); ``window_fraction``:
    part of the film compared (at least ``min_windows`` cells, at most
    ``max_windows``): more pixels, more signal and more samples.
    ``spp``: samples per pixel of each of the first pair's renders; ``max_spp``:
    the most the racing raises it to (each spp is a kernel of its own, compiled once and cached). ``z``: standard errors by which a lens
    must be worse than the best to be out. ``zoom_rounds``, ``zoom_points``:
    rounds of the local grid and its points per side. ``starts``: most
    starts handed on (the twin across the nearer depth is one).
    """

    grid_shape: tuple = (12, 8)
    window: int = 16
    window_fraction: float = 0.2
    min_windows: int = 8
    max_windows: int = 64
    spp: int = 2
    max_spp: int = 32
    z: float = 3.0
    zoom_rounds: int = 2
    zoom_points: int = 5
    starts: int = 3

    def __post_init__(self):
        for name in ("window", "min_windows", "max_windows", "spp", "max_spp", "zoom_points", "starts"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SearchConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if not (0 < self.window_fraction <= 1):
            raise ValueError(f"SearchConfig.window_fraction must be in (0, 1], got {self.window_fraction!r}")
        if self.max_spp < self.spp:
            raise ValueError(f"SearchConfig.max_spp ({self.max_spp}) < spp ({self.spp})")


# --------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------

def _cell_depths(scene, centres) -> np.ndarray:
    """Camera-axis depth of the surface a pinhole ray sees through each (x, y) pixel position (inf: a miss)."""
    h, w = film_size(scene)
    return pinhole_depths(scene, np.asarray(centres, dtype=np.float64) / (w, h))


def choose_windows(scene, target, weight, config: SearchConfig):
    """Top-left pixels (x, y) of the windows to compare, and their side.

    Cells of ``window`` pixels on a grid centred on the film (fully used
    pixels only), ranked by the target's squared gradient; picked in turn
    from four bands of depth, best first in each, until ``window_fraction``
    of the cells (at least ``min_windows``).
    """
    h, w = target.shape[:2]
    side = config.window if min(h, w) >= 64 else max(4, config.window // 2)
    nx, ny = w // side, h // side
    if nx * ny == 0:
        raise ValueError(f"target: {w}x{h} is smaller than one {side}-pixel window")
    ox, oy = (w - nx * side) // 2, (h - ny * side) // 2
    gx = np.zeros(target.shape[:2])
    gy = np.zeros(target.shape[:2])
    gx[:, :-1] = np.sum(np.diff(target, axis=1) ** 2, axis=-1) * weight[:, 1:, 0] * weight[:, :-1, 0]
    gy[:-1] = np.sum(np.diff(target, axis=0) ** 2, axis=-1) * weight[1:, :, 0] * weight[:-1, :, 0]
    energy = (gx + gy)[oy:oy + ny * side, ox:ox + nx * side].reshape(ny, side, nx, side).sum(axis=(1, 3))
    used = weight[oy:oy + ny * side, ox:ox + nx * side, 0].reshape(ny, side, nx, side).min(axis=(1, 3)) > 0
    cells = [(ox + i * side, oy + j * side) for j in range(ny) for i in range(nx) if used[j, i]]
    if not cells:
        raise ValueError("mask: no window of the film is fully unmasked")
    score = np.array([energy[(y - oy) // side, (x - ox) // side] for x, y in cells])
    depth = _cell_depths(scene, [(x + side / 2, y + side / 2) for x, y in cells])
    finite = np.isfinite(depth)
    logd = np.where(finite, np.log(np.where(finite, depth, 1.0)), np.inf)
    edges = np.quantile(logd[finite], [0.25, 0.5, 0.75]) if finite.any() else []
    band = np.searchsorted(edges, logd)  # 0..3; misses (inf) fall in the farthest band
    n = min(len(cells), config.max_windows, max(config.min_windows, int(round(config.window_fraction * len(cells)))))
    queues = [sorted(np.flatnonzero(band == b), key=lambda i: -score[i]) for b in range(4)]
    chosen = []
    while len(chosen) < n:
        for q in queues:
            if q and len(chosen) < n:
                chosen.append(q.pop(0))
    return [cells[i] for i in sorted(chosen)], side


@dataclass
class Windows:
    """The target's windows and the renderer's view of them: what the global stage compares."""

    scene: object
    origins: list            # top-left (x, y) of each window
    side: int
    target: np.ndarray       # (n_win * side, side, C): the windows stacked as one image
    weight: np.ndarray       # (n_win * side, side, 1)
    fit_gain: bool
    renderer: object         # a thinlens.bridge.Renderer of the scene

    @classmethod
    def of(cls, scene, target, weight, renderer, fit_gain, config: SearchConfig):
        origins, side = choose_windows(scene, target, weight, config)
        cut = lambda a: np.concatenate([a[y:y + side, x:x + side] for x, y in origins])  # noqa: E731
        return cls(scene, origins, side, cut(target), cut(weight), fit_gain, renderer)

    @property
    def n_used(self) -> float:
        return float(self.weight.sum()) * self.target.shape[-1]

    def render(self, lenses, spp, seed) -> np.ndarray:
        """The windows at each lens: (n_lenses, n_win * side, side, C)."""
        imgs = self.renderer.windows(lenses, self.origins, (self.side, self.side), seed, spp)
        return imgs.reshape(len(lenses), -1, self.side, imgs.shape[-1]).astype(np.float64)

    def residuals(self, pairs) -> np.ndarray:
        """g I - T, masked, of pairs (n, 2, ...) of renders, one pair a lens, g each pair's exposure gain
        (:func:`gains`, for all lenses at once)."""
        if not self.fit_gain:
            return (pairs - self.target) * self.weight
        g = gains(pairs, self.target, self.weight)
        return (g[:, None, None, None, :] * pairs - self.target) * self.weight


# --------------------------------------------------------------------------
# Scores: noise-corrected losses and the noise of their differences
# --------------------------------------------------------------------------

@dataclass
class Scores:
    """Corrected losses of lenses from one pair of seeds, with what their differences' noise needs."""

    lenses: list
    spp: int
    r: np.ndarray            # (n, 2, P, C): each lens's residual pair, pixels flattened
    n_used: float

    @property
    def loss(self) -> np.ndarray:
        return np.einsum("npc,npc->n", self.r[:, 0], self.r[:, 1]) / self.n_used

    def gap(self, i: int, j: int) -> float:
        """(loss_i - loss_j) / its Monte Carlo standard error.

        Per pixel, d = x_a x_b - y_a y_b (x of lens i, y of lens j, a and b
        the two seeds); its variance is estimated by e^2, e = (x_a^2 - x_b^2 -
        y_a^2 + y_b^2) / 2 summed over channels (:func:`pair_variance`).
        Common random numbers make the two lenses' terms alike, and the
        difference's noise small, where they render alike.
        """
        (xa, xb), (ya, yb) = self.r[i], self.r[j]
        var = pair_variance(xa, xb, ya, yb)
        diff = float(np.sum(xa * xb) - np.sum(ya * yb))
        return diff / math.sqrt(var) if var > 0 else (math.inf if diff > 0 else -math.inf if diff < 0 else 0.0)


def _bucket(n: int) -> int:
    """Lenses per launch, padded to a power of two (at least 8): a mosaic of another size is another kernel,
    whose compilation costs more than the padding's samples."""
    return max(8, 1 << (int(n) - 1).bit_length())


def score(windows: Windows, lenses, spp: int, seeds, run=None, stage="search") -> Scores:
    """Render the windows at every lens at two seeds (``seeds``: a pair), one launch each, and score them."""
    n = len(lenses)
    padded = list(lenses) + [lenses[-1]] * (_bucket(n) - n)
    r = windows.residuals(np.stack([windows.render(padded, spp, sd)[:n] for sd in seeds], axis=1))
    out = Scores(list(lenses), spp, r.reshape(n, 2, -1, r.shape[-1]), windows.n_used)
    if run is not None:
        run.stage = stage
        for idx, (lens, loss) in enumerate(zip(lenses, out.loss)):
            run.renders += 2
            run.iteration = idx
            run.log("corrected", lens, float(loss))
    return out


# --------------------------------------------------------------------------
# The search
# --------------------------------------------------------------------------

@dataclass
class SearchResult:
    """Starts (internal coordinates, best first) and what the search saw."""

    starts: list
    windows: Windows
    best_loss: float
    spp: int                                   # samples per half of the last racing round
    evaluations: int = 0                       # lenses scored
    rounds: list = field(default_factory=list)  # (stage, lenses, spp) per racing round


def _race(windows, zs, shape, coords, config, seed_base, run, result, stage) -> tuple[np.ndarray, np.ndarray]:
    """Score the grid points ``zs`` (internal coords, ``shape`` = rows x columns); while lenses beyond the
    best's neighbours are within ``z`` standard errors of it (another basin, or the flat no-blur valley
    along the smallest apertures), score those again at 4x the samples, up to ``max_spp``.

    Returns (losses, in): each point's latest loss and whether noise cannot rule it out.
    """
    zs = np.asarray(zs, dtype=np.float64)
    live = np.arange(len(zs))
    losses = np.full(len(zs), np.inf)
    spp, k = config.spp, 0
    while True:
        lenses = [coords.to_lens_np(z) for z in zs[live]]
        sc = score(windows, lenses, spp, (_seeds(seed_base, 2 * k), _seeds(seed_base, 2 * k + 1)), run, stage)
        result.evaluations += len(live)
        result.rounds.append((stage, len(live), spp))
        losses[live] = sc.loss
        best = int(np.argmin(sc.loss))
        alive = live[[i == best or sc.gap(i, best) < config.z for i in range(len(live))]]
        result.spp = spp
        if spp * 4 > config.max_spp or grid_reach(alive, live[best], shape) <= 1:
            inside = np.zeros(len(zs), bool)
            inside[alive] = True
            return losses, inside
        live, spp, k = alive, spp * 4, k + 1


def grid_reach(points, best, shape) -> int:
    """How many grid steps (the larger of rows and columns) the farthest of ``points`` lies from ``best``."""
    bi, bj = divmod(int(best), shape[1])
    return max((max(abs(i - bi), abs(j - bj)) for i, j in (divmod(int(p), shape[1]) for p in points)), default=0)


def _zoom(windows, zs, live, h, coords, config, seed_base, run, result, stage):
    """For each start in ``zs`` with ``live`` true, the best of a local grid of ``zoom_points``^2 points within +-h
    of it, all scored in one launch per seed (one round of samples: the refinement, not this, finds the root
    within the noise); the others stay where they are. Returns the new starts, which of them are still
    within ``z`` standard errors of the best point scored (common random numbers across all of them), and
    the best loss."""
    offs = np.linspace(-1, 1, config.zoom_points)
    local = np.array([(a * h[0], b * h[1]) for a in offs for b in offs])
    groups = [np.asarray(z) + local for z, on in zip(zs, live) if on]
    groups = [g[g[:, 0] > 0] for g in groups]  # focus_dist > 0
    pts = np.concatenate(groups)
    sc = score(windows, [coords.to_lens_np(p) for p in pts], config.spp, (_seeds(seed_base, 0), _seeds(seed_base, 1)),
               run, stage)
    result.evaluations += len(pts)
    result.rounds.append((stage, len(pts), config.spp))
    best = int(np.argmin(sc.loss))
    out, still, start, groups = list(zs), list(live), 0, iter(groups)
    for i, on in enumerate(live):
        if on:
            g = next(groups)
            j = start + int(np.argmin(sc.loss[start:start + len(g)]))
            out[i], still[i] = g[j - start], j == best or sc.gap(j, best) < config.z
            start += len(g)
    return out, still, float(sc.loss[best])
def grid(coords, depth_range, pixel_tan: float, config: SearchConfig):
    """The grid's s and v values: focus 0.5 x nearest to 30 x farthest depth, tan(angle/2) 0.15 px to 0.9."""
    z_lo, z_hi = depth_range
    s = np.linspace(coords.z_ref / (30 * z_hi), coords.z_ref / (0.5 * z_lo), config.grid_shape[0])
    v = np.log(np.geomspace(0.15 * pixel_tan, 0.9, config.grid_shape[1]))
    return s, v


def _starts(zs, losses, inside, n_s, n_v, most):
    """Grid points to start from: the best, then the best of focus rows at least two rows from those chosen.

    A further start must be within the race (noise cannot rule it out) or a
    local minimum along focus in its aperture column (a twin's basin, which a
    coarse grid may see only as a shoulder); and better than the smallest
    aperture of its row (the flat no-blur plateau, where a minimum is noise).
    """
    L = losses.reshape(n_s, n_v)
    order = np.argsort(losses)
    chosen = [int(order[0])]
    for idx in order[1:]:
        if len(chosen) >= most or not np.isfinite(losses[idx]):
            break
        i, j = divmod(int(idx), n_v)
        if any(abs(i - c // n_v) < 2 for c in chosen) or L[i, j] >= L[i, 0]:
            continue
        local_min = (i == 0 or L[i - 1, j] > L[i, j]) and (i == n_s - 1 or L[i + 1, j] > L[i, j])
        if inside[idx] or local_min:
            chosen.append(int(idx))
    return [zs[c] for c in chosen]


def global_search(scene, target, weight, coords, depth_range, pixel_tan, *, renderer, fit_gain, seed, run,
                  config: SearchConfig = SearchConfig()) -> SearchResult:
    """Starts for the refinement from a grid, racing and zoom over windows of the target (see the module)."""
    windows = Windows.of(scene, target, weight, renderer, fit_gain, config)
    s, v = grid(coords, depth_range, pixel_tan, config)
    zs = np.array([(a, b) for a in s for b in v])
    result = SearchResult([], windows, math.inf, config.spp)
    losses, inside = _race(windows, zs, (len(s), len(v)), coords, config, _seeds(seed, 100), run, result, "search")
    starts = _starts(zs, losses, inside, len(s), len(v), config.starts)
    step = np.array([s[1] - s[0] if len(s) > 1 else 0.1 * s[0], v[1] - v[0] if len(v) > 1 else 0.5])
    live = [True] * len(starts)
    for rnd in range(config.zoom_rounds):
        starts, live, loss = _zoom(windows, starts, live, step / 2 ** (rnd + 1), coords, config,
                                   _seeds(seed, 200 + rnd), run, result, "zoom")
        result.best_loss = min(result.best_loss, loss)
    result.starts = starts
    return result
