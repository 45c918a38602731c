"""The flow Jacobian split at the camera ray's first vertex: the emission seen there by the AD method, the rest by flow.

    .venv/bin/python scripts/experiments/emission_split.py [--scenes interior,garden,spheres] [--spp 256] [--seeds 3]

The image is linear in the radiance, so d I = d I_seen + d I_rest. Two splits:

- area lights only: ``jacobian(split_emission=True)`` (``thinlens.emission``, the default's where a
  uniform area light is seen), I_seen the area emission camera rays hit first;
- every emitter, the sky too: I_seen the emission seen directly (``path`` with max_depth 1, by the
  AD method) and I_rest the scene's integrator with ``hide_emitters`` (by flow).

Per scene (64 px wide, its lens, ``thinlens.benchmarks.JACOBIAN_SCENES``; ``direct`` and ``path``
scenes), --seeds seeds each: noise/norm (the seed-to-seed spread over the norm of flow's whole
mean; focus_dist, angle) of flow on the whole image and of either split, and how far each split's
mean is from flow's whole (in the same norm: both means' own noise is in it). docs/jacobian.md §5
has the figures.
"""
import argparse
import os
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens.benchmarks import JACOBIAN_SCENES, jacobian_scene  # noqa: E402
from thinlens.integrators import _setting, integrator_name  # noqa: E402
from thinlens.validation import seed_spread  # noqa: E402


def rest_integrator(integ):
    """The scene's ``direct`` or ``path`` with ``hide_emitters`` (None for another integrator)."""
    name = integrator_name(integ)
    if name == "PathIntegrator":
        props = {"type": "path", "max_depth": int(_setting(integ, "max_depth", -1)),
                 "rr_depth": int(_setting(integ, "rr_depth", 5))}
    elif name == "DirectIntegrator":
        props = {"type": "direct", "emitter_samples": int(_setting(integ, "emitter_samples", 1)),
                 "bsdf_samples": int(_setting(integ, "bsdf_samples", 1))}
    else:
        return None
    return mi.load_dict({**props, "hide_emitters": True})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="interior,garden,spheres")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    emitted = mi.load_dict({"type": "path", "max_depth": 1})
    print("| scene | flow, whole | area lights split | its mean - whole's | every emitter split | its mean - whole's |")
    print("|---|---|---|---|---|---|")
    for name in a.scenes.split(","):
        _, (f, ang), _, _ = JACOBIAN_SCENES[name]
        sc = jacobian_scene(name, a.spp, 64)
        rest = rest_integrator(sc.integrator())
        if rest is None:
            print(f"| {name} | (integrator {integrator_name(sc.integrator())}: not split) |||||")
            continue

        def runs(method, integ=None, split=False):
            return np.stack([np.asarray(tl.jacobian(sc, focus_dist=f, defocus_angle=ang, spp=a.spp, seed=100 + s,
                                                    integrator=integ, method=method, split_emission=split)[1],
                                        np.float64) for s in range(a.seeds)])
        whole, lights = runs("flow"), runs("flow", split=True)
        every = runs("flow", rest) + runs("ad", emitted)
        norm = np.sqrt((whole.mean(0) ** 2).sum(axis=(0, 1, 2)))

        def gap(x):
            return np.sqrt(((x.mean(0) - whole.mean(0)) ** 2).sum(axis=(0, 1, 2))) / norm

        def cell(x):
            return " · ".join(f"{v:.3f}" for v in x)
        print(f"| {name} | {cell(seed_spread(whole) / norm)} | {cell(seed_spread(lights) / norm)} | "
              f"{cell(gap(lights))} | {cell(seed_spread(every) / norm)} | {cell(gap(every))} |", flush=True)


if __name__ == "__main__":
    main()
