"""Benchmark of Eq. 14: the vectorized solver against a scalar brentq loop, measured in the same run.

Rig A of Table 1 (θ = 30°, annular gap, m = 0) with the reference limestone: widths uniform in
50-300 mm, v_peak uniform in 0-0.3 m/s, b_min from Eq. 6 and the default VibrationCurve (docs/model.md §6.4).
The vectorized :func:`plant_model.discharge.steady_discharge_velocity` runs over all n pairs; an
independent scalar solve of Eq. 14 (``scipy.optimize.brentq``, written out here from docs/model.md §3-4)
runs over a random sample of them. Both must agree to 1e-10 relative on the sample. The two run
interleaved, ``--repeat`` rounds (:func:`_goals.paired_rounds`), so that each round's speed-up
compares runs made under the same load.

Usage::

    python benchmarks/bench_eq14.py [--n 1000000] [--sample 2000] [--seed 0] [--repeat 3]

Prints each path's wall time as min, median and spread over the rounds with its evaluations per
second (of the median), the speed-up per round (the ratio of the two rates, paired) as min,
median and spread, the load average before and after, and the largest relative residual of
Eq. 14. Goals (the issue): speed-up >= 100x and >= 1e6 evaluations/s of the vectorized path,
both judged on the medians. Exit status 0 if the two solvers agree (and, with ``--check-goals``, the
goals are met), 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

if importlib.util.find_spec("plant_model") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, Spread, load_line, paired_ratio, paired_rounds, report

from plant_model.bridge import WEDGE, G, powder_minimum_outlet_width
from plant_model.discharge import eq14_residual, steady_discharge_velocity
from plant_model.materials import AIR, REFERENCE_LIMESTONE
from plant_model.vibration import VibrationCurve
from pulsectl.commands.options import DefaultsHelpFormatter

THETA_RAD = math.radians(30.0)
GOAL_SPEEDUP = 100.0
GOAL_RATE_PER_S = 1e6
AGREEMENT_RTOL = 1e-10


def eq14_brentq(b, b_min, m, theta, rho_b, eps, d, rho_f, eta):
    """Eq. 14 solved for one point by brentq on its fixed-point form, 0 where b <= b_min.

    v = sqrt{b·g(1−b_min/b) / (2(m+1)tanθ·[1 + b/(2(m+1)tanθ)·(dp/dh_B)/(ρ_b v²)])}, with
    Eqs. 9, 10, 12 and 13 written out from docs/model.md §3 (no plant_model code).
    """
    if b <= b_min:
        return 0.0
    lift = b * G * (1.0 - b_min / b)
    geo = 2.0 * (m + 1.0) * math.tan(theta)
    s = (1.0 - eps) ** (1.0 / 3.0)
    x = s / (0.95 - s)
    lam = 24.0 * (1.0 + 0.692 * (x + 0.5 * x * x))
    mid = 4.0 * (1.0 + 0.12 * x**1.5)
    bed = 0.75 * rho_f / d * (1.0 - eps) / eps**2

    def f(v):
        re = v / eps * d * rho_f / eta
        eu = lam / re + mid / math.sqrt(re) + 0.4 + 0.891 * x * re**-0.1
        return v - math.sqrt(lift / (geo * (1.0 + b / geo * bed * eu / rho_b)))

    hi = math.sqrt(lift / geo)  # the drag-free velocity: f(hi) > 0
    lo = hi
    while f(lo) >= 0.0:
        lo *= 1e-3
    return brentq(f, lo, hi, xtol=1e-300, rtol=1e-15, maxiter=500)


def build_inputs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n (width, v_peak) pairs for rig A's gap and their b_min (Eq. 6 and the vibration curve)."""
    rng = np.random.default_rng(seed)
    width = rng.uniform(0.050, 0.300, n)
    v_peak = rng.uniform(0.0, 0.3, n)
    rest = powder_minimum_outlet_width(WEDGE, half_angle_rad=THETA_RAD, powder=REFERENCE_LIMESTONE)
    b_min = VibrationCurve().b_min(v_peak, shape=WEDGE, b_min_rest_wedge_m=rest)
    return width, v_peak, b_min


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=DefaultsHelpFormatter
    )
    parser.add_argument("--n", type=int, default=1_000_000, help="pairs for the vectorized path")
    parser.add_argument("--sample", type=int, default=2000, help="pairs for the scalar brentq loop")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random pairs")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds of the two paths")
    parser.add_argument("--check-goals", action="store_true", help="exit 1 if a goal is missed")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.n < 1 or not 1 <= args.sample <= args.n or args.repeat < 1:
        parser.error("need n >= 1, 1 <= sample <= n and repeat >= 1")

    p, air = REFERENCE_LIMESTONE, AIR
    params = dict(
        shape=WEDGE,
        half_angle_rad=THETA_RAD,
        bulk_density_kg_m3=p.bulk_density_kg_m3,
        porosity=p.porosity,
        permeation_size_m=p.permeation_size_m,
        fluid_density_kg_m3=air.density_kg_m3,
        viscosity_pa_s=air.viscosity_pa_s,
    )
    width, _, b_min = build_inputs(args.n, args.seed)

    idx = np.random.default_rng(args.seed + 1).choice(args.n, size=args.sample, replace=False)
    scalar_args = (
        WEDGE,
        THETA_RAD,
        p.bulk_density_kg_m3,
        p.porosity,
        p.permeation_size_m,
        air.density_kg_m3,
        air.viscosity_pa_s,
    )
    sample_w, sample_bmin = width[idx].tolist(), b_min[idx].tolist()
    answers: dict[str, np.ndarray] = {}

    def vectorized() -> float:
        start = time.perf_counter()
        answers["v"] = steady_discharge_velocity(width, b_min, **params)
        return time.perf_counter() - start

    def scalar() -> float:
        start = time.perf_counter()
        answers["v_ref"] = np.array(
            [eq14_brentq(w, bm, *scalar_args) for w, bm in zip(sample_w, sample_bmin, strict=True)]
        )
        return time.perf_counter() - start

    steady_discharge_velocity(width[:1000], b_min[:1000], **params)  # warm-up
    for w, bm in zip(sample_w[:10], sample_bmin[:10], strict=True):  # warm-up
        eq14_brentq(w, bm, *scalar_args)
    before = load_line()
    times = paired_rounds({"vectorized": vectorized, "scalar": scalar}, args.repeat)
    after = load_line()
    v, v_ref = answers["v"], answers["v_ref"]
    # Seconds per evaluation, round by round: their paired ratio is the ratio of the two rates.
    per_eval_vec = Spread(tuple(t / args.n for t in times["vectorized"].values))
    per_eval_scalar = Spread(tuple(t / args.sample for t in times["scalar"].values))
    speedup = paired_ratio(per_eval_scalar, per_eval_vec)

    v_sample = v[idx]
    zero_ok = bool(np.all((v_sample == 0.0) == (v_ref == 0.0)))
    flowing_s = v_ref > 0.0
    rel_diff = float(np.max(np.abs(v_sample[flowing_s] / v_ref[flowing_s] - 1.0), initial=0.0))
    agree = zero_ok and rel_diff <= AGREEMENT_RTOL

    flowing = width > b_min
    residual = float(
        np.max(np.abs(eq14_residual(v[flowing], width[flowing], b_min[flowing], **params)), initial=0.0)
    )
    rate_vec = args.n / times["vectorized"].median
    rate_scalar = args.sample / times["scalar"].median

    print(f"Eq. 14, rig A gap (θ = 30°, wedge), reference limestone; numpy {np.__version__}")
    print(f"pairs: {args.n} vectorized (flowing {flowing.mean():.1%}), {args.sample} scalar sample")
    print(f"{before} (before)")
    print(
        f"vectorized steady_discharge_velocity: {times['vectorized'].text(' s', 4)}"
        f" -> {rate_vec:,.0f} evaluations/s (median)"
    )
    print(
        f"scalar brentq loop:                   {times['scalar'].text(' s', 4)}"
        f" -> {rate_scalar:,.0f} evaluations/s (median)"
    )
    print(f"speed-up, paired rounds: {speedup.text('x', 0)}")
    print(f"{after} (after)")
    print(
        f"max relative difference on the sample: {rel_diff:.2e} (limit {AGREEMENT_RTOL:.0e}),"
        f" zeros agree: {zero_ok}"
    )
    print(f"max relative residual of Eq. 14 over all flowing pairs: {residual:.2e}")
    verdict, goals = report(
        [
            Goal(
                "speed-up over brentq (median of paired rounds)", speedup.median, GOAL_SPEEDUP, "x", digits=0
            ),
            Goal("vectorized rate (median)", rate_vec, GOAL_RATE_PER_S, " evaluations/s", digits=0),
        ]
    )
    print(verdict)
    if not agree:
        print("FAIL: the vectorized solver and brentq disagree", file=sys.stderr)
        return 1
    if args.check_goals and not goals:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
