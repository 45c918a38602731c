"""The fit's outcome: :class:`FitResult`, with structured fields in the manner of optimistix's ``Solution``."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SOLVERS = ("levenberg-marquardt", "gauss-newton", "bfgs", "nelder-mead")
PARAMS = ("focus_dist", "defocus_angle")


STATUSES = ("converged", "undetermined", "failed")


@dataclass
class FitResult:
    """The outcome of :func:`fit`, in world units and degrees.

    ``status``: ``converged``; ``undetermined`` (the image does not
    determine a parameter: a near-pinhole image, a single depth; the warnings
    say which); ``failed`` (the final stage did not converge).
    ``covariance``: 2x2 of (focus_dist, defocus_angle); ``gains``: the
    target / render exposure per channel (None with exposure fixed);
    ``blur_z``: score test of a depth-independent blur (another pixel filter;
    None where not run); ``corner_z``: standard errors by which the no-blur
    image fits worse than the estimate; ``loss``: the noise-corrected loss
    mean((I_a - T)(I_b - T)) of the final pair (None without one); ``precision``: the goal,
    ``precision_met``: whether both stderrs are within it, ``spp``: the final
    stage's samples per pixel; ``stages``: per stage (search, zoom, refine,
    final, corner, ...) its evaluations, renderer calls and seconds.
    ``target_filter``: the pixel filter the fit rendered for the target (a
    :mod:`thinlens.filters` spec; None: the box pixel); a film's own Mitsuba
    ``rfilter`` other than a box is rendered as the sensor's ``pixel_filter``
    on a box film (:func:`thinlens.camera.with_box_film`). With
    ``target_filter="estimate"``, ``target_blur`` and ``target_blur_stderr``
    (px^2): the variance of the Gaussian blur of the box pixel estimated for
    the target (negative: sharper than a box), ``filter_shape_z`` the score
    test of a kernel shape the blurred box does not have (its 4th cumulant:
    negative lobes), and the stages and history of every fit it took, each
    entry with its ``fit`` index and filter.

    ``jacobian``: the lens Jacobian of the final stage (``ad`` or ``flow``);
    ``jacobian_trials``: with ``fit(jacobian="auto")``, each candidate's pair
    at the first final round's root that chose it (:class:`thinlens.fitting.choice.JacobianTrial`:
    method, spp, seconds, rel_own, rel_first, rel_second, bread_noise), then each trial a later
    round scaled up to its measured variance (``scaled``, ``at_spp``; :func:`thinlens.fitting.choice.revise`);
    empty where no trial ran.

    ``weights``: how the final stage weighed the pixels, ``"noise"`` (by
    1/sigma, ``FitConfig.noise_weights``: :mod:`thinlens.fitting.weights`)
    or ``"flat"`` (alike: the goal met in the first round, the weights not
    paying, or the weighted estimate departed from the flat one beyond
    noise); ``weights_gap_z``: the gap between the two estimates, in its
    standard errors (the larger of the two parameters'; None where not
    computed), beyond ``FitConfig.weights_gap`` a ``misfit:`` warning.
    ``history`` holds one entry per renderer evaluation: ``stage``,
    ``iteration`` (the solver's iteration in that stage, or the search's
    lens), ``kind`` (render, jacobian, pair, or corrected for a
    noise-corrected loss), ``params`` [focus_dist, defocus_angle], ``loss``
    (mean squared masked residual there), ``renders`` (renderer calls so far:
    a primal render or a Jacobian counts one each; the search's windows of
    one lens count one per seed), ``wall_time`` (seconds since the start) and,
    for an evaluation made by a solver step, ``estimate``: the solver's
    estimate after that step.
    """

    focus_dist: float
    defocus_angle: float
    focus_dist_stderr: float
    defocus_angle_stderr: float
    status: str
    message: str
    warnings: list = field(default_factory=list)
    covariance: list | None = None
    gains: list | None = None
    blur_z: float | None = None
    corner_z: float | None = None
    loss: float | None = None
    precision: float | None = None
    precision_met: bool = False
    spp: int = 0
    target_filter: str | None = None
    target_blur: float | None = None
    target_blur_stderr: float | None = None
    filter_shape_z: float | None = None
    jacobian: str = "ad"
    jacobian_trials: list = field(default_factory=list)
    weights: str = "flat"
    weights_gap_z: float | None = None
    stages: list = field(default_factory=list)
    history: list = field(default_factory=list)
    renders: int = 0
    wall_time_s: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, path) -> None:
        """Write the result's fields as JSON, atomically."""
        import os
        import tempfile
        path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent or ".")
        with os.fdopen(fd, "w") as fh:
            json.dump(self.to_dict(), fh, indent=1, default=_json_default)
        os.replace(tmp, path)

    def summary(self) -> str:
        lines = [f"focus_dist    = {self.focus_dist:.6g} ± {self.focus_dist_stderr:.3g}",
                 f"defocus_angle = {self.defocus_angle:.6g} ± {self.defocus_angle_stderr:.3g} deg",
                 f"status: {self.status} ({self.message})",
                 f"renders: {self.renders}, wall time: {self.wall_time_s:.1f} s, final spp: {self.spp}"]
        if self.target_blur is not None:
            lines.append(f"target filter: the box pixel blurred by a Gaussian of variance {self.target_blur:.3g} ± "
                         f"{self.target_blur_stderr:.2g} px^2 (rendered: {self.target_filter})")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
