"""The fit's settings: :class:`FitConfig`, a frozen object passed to :func:`thinlens.fit`, and the choices it names."""
from __future__ import annotations

from dataclasses import dataclass

from .search import SearchConfig

SOLVERS = ("levenberg-marquardt", "gauss-newton", "bfgs", "nelder-mead")


#: ``exposure`` values of :func:`fit`: "fit" makes one gain per channel between render and target
#: a nuisance parameter (profiled out at every evaluation, see :func:`gains`); "fixed" takes the
#: render's radiometry as the target's.
EXPOSURES = ("fit", "fixed")


@dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit` that trade cost, precision and robustness; pass one to change them.

    ``precision``: the relative standard error wanted on both parameters; the
    final stage raises its spp (fresh seeds, from where it ended) until both
    stderrs are within it, up to ``max_spp_factor`` times the fit's spp. It
    stops early, with a warning, where the target's own noise alone exceeds
    the goal (more renders cannot help). 0 or None: one final stage.
    ``search``: the global stage (:class:`thinlens.search.SearchConfig`).
    ``refine_step``: the spp/4 refinement ends at its first Newton step under
    this many Monte Carlo standard errors (the point it reaches is taken).
    ``one_step``: the same for the final stage, whose last point is the
    result, provided the step is also under ``one_step_max_rel`` of each
    parameter (where the image determines a parameter only to a few percent,
    a step of a few standard errors crosses a curved valley). Short, so that
    the result is the root and not where the path to it passed: the error of
    a one-step estimate is second order in its step only where Newton's
    matrix is the estimating equation's derivative, and under a misfit
    (another renderer's image) it misses the residual's curvature term, so
    the error grows with the step. On Blender's image 8 standard errors left
    two fits of it 3.4 standard errors apart; 0.5 brought them within 0.3
    (docs/fit.md). ``corner_z``: the estimate must beat the
    no-blur image by this many standard errors of their loss difference for
    the status ``converged``. ``jackknife``: the cluster jackknife for the
    covariance (False: the plain cluster sandwich).

    ``ambiguous``: two refined starts whose corrected losses differ by less
    than this many standard errors are within noise (a warning names the
    runner-up). ``drop_ratio``, ``drop_se``: a further start is dropped at its
    first evaluation when even its Newton model's predicted loss exceeds the
    best start's by ``drop_se`` standard errors and by the ratio
    ``drop_ratio`` (the ratio keeps twins, whose losses differ by a few
    percent, when another renderer's target leaves a large common misfit).
    ``same_root``: iterates closer than this (internal units: relative inverse
    focus, log tan) are one root. ``twin_misfit``: the best refined start's
    twins (lenses whose blur over the scene's depths is within this relative
    RMS of its own, :mod:`thinlens.fitting.twins`) are refined too where no
    start reached them (0: never). ``max_move``: the longest Newton step
    (internal units), so that one noisy Jacobian cannot throw the iterate away.
    ``lm_step0``: Levenberg-Marquardt's first trust-region step 1/lambda_0 on
    residuals scaled to J^T J ~ 2 (optimistix's 1 damped the weak direction of
    the valley of equal blur; 1e3 threw fits from a poor start far off).
    ``blur_z``: a warning when the score test of a depth-independent blur
    (another pixel filter) is beyond this many standard errors (under a
    correct model it is centred, with sd about 1.4 on the examples).

    ``spp_margin``: where fit() is not given ``spp``, the final stage starts
    at the fewest spp (spp/4 times a power of two, below spp) at which the
    refinement's last pair predicts both stderrs within this fraction of
    the precision goal (:func:`thinlens.fitting.stages.first_spp`); 0: at
    spp always.

    ``noise_weights``: the final stage weighs each pixel by 1/sigma,
    sigma^2 its renders' local variance over a (2 ``noise_radius`` + 1)^2
    window, floored at ``noise_floor`` times its mean
    (:mod:`thinlens.fitting.weights`). ``"auto"`` (the default): where the
    first final round misses the precision goal, its pair gives sigma, and
    the later rounds are weighted while they find the weighted estimate's
    relative variance below the flat one's (the pair gives both); a fit
    that meets its goal at once, or whose scene's noise is even, stays flat
    and pays nothing. ``True``: always, from a pilot pair at the refined
    lens (one more render at the fit's spp); ``False``: never. The weights
    pay for a target from the scene's own renderer (path tracing, area
    lights: up to 80x less variance); another renderer's image leans on the
    pixels the renders find quiet, and its departures there. The final pair
    gives the flat estimate too: where the two differ by more than
    ``weights_gap`` standard errors of their gap (that normal tail's
    Student-t quantile for the pixel clusters' count less one: 3.85 at
    32x24, 3.17 at 64x48), the flat one is reported,
    its covariance widened by the gap, with a ``misfit:`` warning.

    With ``target_filter="estimate"`` (:mod:`thinlens.fitting.target_blur`):
    ``blur_fits``, the most fits of the lens with the target's blur s
    updated between them; ``blur_settle``: s has settled when its step is
    within this many of its standard errors, or moves the lens by less than
    this many of the lens' standard errors; ``blur_evidence``: s leaves 0
    (the box pixel) only for a step beyond this many standard errors.
    """

    precision: float | None = 0.005
    max_spp_factor: int = 16
    search: object = None
    refine_step: float = 4.0
    refine_frac: float = 0.5
    one_step: float = 0.5
    one_step_max_rel: float = 0.02
    corner_z: float = 3.0
    jackknife: bool = True
    ambiguous: float = 3.0
    drop_ratio: float = 1.25
    drop_se: float = 3.0
    same_root: float = 5e-2
    twin_misfit: float = 0.2
    max_move: float = 0.5
    lm_step0: float = 10.0
    blur_z: float = 5.0
    blur_fits: int = 6
    blur_settle: float = 0.5
    blur_evidence: float = 2.0
    spp_margin: float = 0.7
    noise_weights: bool | str = "auto"
    noise_radius: int = 2
    noise_floor: float = 0.3
    weights_gap: float = 3.0

    def __post_init__(self):
        if self.search is None:
            object.__setattr__(self, "search", SearchConfig())
        if self.precision is not None and not (0 <= self.precision < 1):
            raise ValueError(f"precision must be in [0, 1) (a relative stderr), got {self.precision!r}")
        if not (0 <= self.spp_margin <= 1):
            raise ValueError(f"spp_margin must be in [0, 1] (a fraction of the precision goal), got {self.spp_margin!r}")
        if int(self.blur_fits) < 1:
            raise ValueError(f"blur_fits must be >= 1, got {self.blur_fits!r}")
        if self.noise_weights not in (True, False, "auto"):
            raise ValueError(f"noise_weights must be True, False or 'auto', got {self.noise_weights!r}")
        if int(self.noise_radius) < 0 or not self.noise_floor > 0:
            raise ValueError(f"noise_radius must be >= 0 and noise_floor > 0, got {self.noise_radius!r}, "
                             f"{self.noise_floor!r}")
        if int(self.max_spp_factor) < 1:
            raise ValueError(f"max_spp_factor must be >= 1, got {self.max_spp_factor!r}")
