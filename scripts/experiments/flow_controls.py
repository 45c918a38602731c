"""Two ways to cut the flow Jacobian's noise, measured against it and not built (docs/jacobian.md §4).

    .venv/bin/python scripts/experiments/flow_controls.py [--scenes spheres,garden,subtle,shapes] [--spp 256] [--seeds 3]

- **shape**: a control variate constant per shape. C(ray) = the area emission at the camera ray's
  first hit plus a constant c_k of the shape k it hits (the mean radiance of the rays that hit k, from a
  pilot of 16 rays a pixel with a fixed seed), or the environment's radiance on a miss. C jumps only
  where primary visibility does, so the AD method's edge term carries its derivative with no
  straddle draw (``thinlens.emission``'s split is c_k = 0 and no environment); flow takes L - C,
  whose silhouettes jump by the shading's departure from c_k only.
- **antithetic**: the rim term (2/t)(L(û) - L(u)) averaged with its mirror (2/t)(L(-û) - L(-u)),
  all four paths on the sample's random numbers: a radiance linear in the lens point cancels
  (six paths a sample instead of four).

Per scene (64 px wide, its lens): noise/norm (the seed-to-seed spread over the norm of the plain
flow's mean; focus_dist · angle) of the plain flow, of each variant, the seconds per Jacobian, and
each variant's mean's distance from the plain one's (in the same norm; both means' noise is in it).
"""
import argparse
import os
import time
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens import camera as C, flow as F  # noqa: E402
from thinlens.benchmarks import JACOBIAN_SCENES, jacobian_scene  # noqa: E402
from thinlens.emission import first_hit_emission  # noqa: E402
from thinlens.validation import seed_spread  # noqa: E402


class ShapeControl(mi.SamplingIntegrator):
    """C(ray): the first hit's area emission plus its shape's constant (``table``: per channel, by the shape's
    registry id), the environment's radiance on a miss."""

    def __init__(self, table, env):
        super().__init__(mi.Properties())
        self.table, self.env = table, env

    def sample(self, scene, sampler, ray, medium=None, active=True):
        si = scene.ray_intersect(mi.Ray3f(ray), active)
        sid = dr.reinterpret_array(mi.UInt32, si.shape)
        c = mi.Color3f(*[dr.gather(mi.Float, self.table[k], sid, si.is_valid()) for k in range(3)])
        val = first_hit_emission(scene, ray, active) + dr.select(si.is_valid(), c, 0.0)
        if self.env is not None:
            val = dr.select(si.is_valid(), val, self.env.eval(si, ~si.is_valid()))
        return val, mi.Bool(True), []

    def aov_names(self):
        return []


class LessControl(mi.SamplingIntegrator):
    """The scene's integrator's radiance less the control's."""

    def __init__(self, inner, control):
        super().__init__(mi.Properties())
        self.inner, self.control = inner, control

    def sample(self, scene, sampler, ray, medium=None, active=True):
        L, valid, aovs = self.inner.sample(scene, sampler, ray, medium, active)
        return L - self.control.sample(scene, sampler, ray, medium, active)[0], valid, aovs

    def aov_names(self):
        return self.inner.aov_names()


def shape_table(scene, sensor, spp=16):
    """Per shape (indexed by registry id, per channel), the mean radiance less emission of camera rays hitting it."""
    W, H = (int(v) for v in sensor.film().crop_size())
    n = W * H * spp
    rng = mi.PCG32(n, mi.UInt64(7), dr.arange(mi.UInt64, n))
    idx = dr.arange(mi.UInt32, n) // spp
    film = mi.Vector2f(mi.Float(idx % W), mi.Float(idx // W)) + mi.Vector2f(rng.next_float32(), rng.next_float32())
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(12345, n)
    with dr.suspend_grad():
        ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), film / mi.ScalarVector2f(W, H),
                                   mi.Point2f(rng.next_float32(), rng.next_float32()))
        L, _, _ = scene.integrator().sample(scene, sampler, mi.RayDifferential3f(ray), None, True)
        L = L - first_hit_emission(scene, ray)
        si = scene.ray_intersect(ray)
        sid, valid = np.array(dr.reinterpret_array(mi.UInt32, si.shape)), np.array(si.is_valid())
        Ln = np.stack([np.array(L[k]) for k in range(3)], 1)
    m = int(sid[valid].max(initial=0)) + 1
    count = np.bincount(sid[valid], minlength=m)
    return [mi.Float((np.bincount(sid[valid], Ln[valid, k], minlength=m) / np.maximum(count, 1)).astype(np.float32))
            for k in range(3)]


def antithetic_pass(scene, sensor, integrator, W, H, spp, seed, S, t, grad, pivot, subtract):
    """``flow._pass`` with the rim term averaged over u and -u (the f-term takes the same average)."""
    n = W * H * spp
    lane = dr.arange(mi.UInt32, n)
    idx = lane // spp
    py = idx // W
    pix = mi.Vector2f(mi.Float(idx - py * W), mi.Float(py))
    res = mi.ScalarVector2f(1.0 / W, 1.0 / H)
    samplers = F._samplers(sensor, seed, n, spp, 4)
    pos, aperture, time_, wav = F._camera_numbers(sensor, samplers)
    u = sensor._disk(aperture)
    u_rim = u * dr.rsqrt(dr.maximum(dr.squared_norm(u), 1e-30))
    position, weight = sensor.filter_position((pix + pos) * res)
    L, L_d = F._radiance(scene, sensor, integrator, samplers[0], position, u, time_, wav, spp, subtract)
    others = [F._radiance(scene, sensor, integrator, sm, position, v, time_, wav, spp, subtract)[1]
              for sm, v in zip(samplers[1:], (u_rim, -u, -u_rim))]
    if weight is not None:
        L, L_d, others = L * weight, L_d * weight, [x * weight for x in others]
    rim = 0.5 * (others[0] - L_d + others[2] - others[1])
    pair, pair_samplers, (time_b, wav_b), use, g = F._film_motion_pair(sensor, seed, lane, idx, spp, pix, pos, u, S,
                                                                       t, grad, pivot)
    f_term = 2.0 * rim * dr.select(use, 1.0 - g, 1.0)
    for sampler, (p, b, w) in zip(pair_samplers, pair):
        L_b = F._radiance(scene, sensor, integrator, sampler, p * res, b, time_b, wav_b, spp, subtract)[1]
        f_term += dr.select(use, L_b - L_d, L_b) * w
    f_sq = dr.sum(dr.square(f_term))
    lanes = (L, rim, f_term)
    dr.eval(lanes, f_sq)
    out = tuple(F._pixel_sum(x, spp) for x in lanes)
    out_sq = dr.block_reduce(dr.ReduceOp.Add, f_sq, spp)
    dr.eval(out, out_sq)
    return out + (out_sq,)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="spheres,garden,subtle,shapes")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print("| scene | plain flow (s) | shape control (s) | its mean - plain's | antithetic rim (s) | its mean - plain's |")
    print("|---|---|---|---|---|---|")
    plain_pass = F._pass
    for name in a.scenes.split(","):
        _, (f, ang), _, _ = JACOBIAN_SCENES[name]
        sc = jacobian_scene(name, a.spp, 64)
        control = ShapeControl(shape_table(sc, C.set_lens(sc, focus_dist=f, defocus_angle=ang)), sc.environment())

        def runs(method="flow", integ=None):
            t0 = time.perf_counter()
            js = np.stack([np.asarray(tl.jacobian(sc, focus_dist=f, defocus_angle=ang, spp=a.spp, seed=100 + s,
                                                  method=method, integrator=integ, split_emission=False)[1],
                                      np.float64) for s in range(a.seeds)])
            return js, (time.perf_counter() - t0) / a.seeds
        plain, t_plain = runs()
        (rest, t_rest), (ctl, t_ctl) = runs(integ=LessControl(sc.integrator(), control)), runs("ad", control)
        F._pass = antithetic_pass
        try:
            anti, t_anti = runs()
        finally:
            F._pass = plain_pass
        norm = np.sqrt((plain.mean(0) ** 2).sum(axis=(0, 1, 2)))

        def cell(x, secs=None):
            return " · ".join(f"{v:.3f}" for v in x) + ("" if secs is None else f" ({secs:.1f})")

        def gap(x):
            return cell(np.sqrt(((x.mean(0) - plain.mean(0)) ** 2).sum(axis=(0, 1, 2))) / norm)
        print(f"| {name} | {cell(seed_spread(plain) / norm, t_plain)} | "
              f"{cell(seed_spread(rest + ctl) / norm, t_rest + t_ctl)} | {gap(rest + ctl)} | "
              f"{cell(seed_spread(anti) / norm, t_anti)} | {gap(anti)} |", flush=True)


if __name__ == "__main__":
    main()
