"""Benchmark of the adaptive controller against three timers, side by side on the same 100 truths.

The truths are drawn (seeded, uniform) around rig A's 160 mm gap with 3 s ramps
(``scenarios/rig_a_gap160_ramps3s.toml``): d_eff ±30 %, the volume below the gap ±30 %, the
amplitude ±15 %, k_inf and v_c ±20 %. The sensors are what a plant has: the silo's load cells
(0.5 kg noise, 0.1 kg resolution) and one level switch at Ψ = 0.4, no level probe. Every
controller is built from the nominal scenario, every plant from its truth:

- ``adaptive``: ``[control] mode = "adaptive"`` (pulsectl.control.adaptive);
- ``nominal timer``: Eqs. 33-34 of the nominal scenario;
- ``robust timer``: the schedule ``pulsectl tune`` recommends with ``[uncertainty]`` of the same
  spreads (uniform, 100 samples, share 0.95);
- ``level (switch)``: level mode on the one switch (``level_probe = false``): stop when it is
  covered, start when it is free.

Criteria per controller, from the third cycle on: truths whose max Ψ <= psi_max + 0.02, and truths
whose steady mean throughput (discharged mass from the third cycle's start to the end, over that
time) is >= 97 % of the truth's ṁ_II. Goals (the issue) for the adaptive controller: >= 98 and >= 95
of 100. Each truth runs ``--horizon`` of simulated time; both cores through a process pool.

Usage::

    python benchmarks/bench_adaptive.py [--truths 100] [--horizon 1500] [--workers 2]

Exit status 0 if the adaptive controller meets both goals (with ``--check-goals``), else 1.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import simpy

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, report

from plant_model.plant import HopperPlant
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.control.controller import PulseController
from pulsectl.control.link import control_loop, link_for
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.scenario.settings import Scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"
#: The sensors of the issue: load cells with 0.5 kg noise and 0.1 kg resolution, one switch at Ψ = 0.4.
SENSORS = {
    "sensors.level_probe": False,
    "sensors.level_switches": [0.4],
    "sensors.mass_noise": "0.5 kg",
    "sensors.mass_resolution": "0.1 kg",
}
#: Relative half-widths of the truths around the nominal: (section.key, half-width, unit).
SPREADS = (
    ("powder.permeation_size", 0.30, "m"),
    ("hopper.volume_below_gap", 0.30, "m^3"),
    ("drive.amplitude", 0.15, "m"),
    ("vibration.k_inf", 0.20, ""),
    ("vibration.v_c", 0.20, "m/s"),
)
#: The same spreads as [uncertainty] for `tune` (uniform half-widths).
UNCERTAINTY = {
    "uncertainty.distribution": "uniform",
    "uncertainty.samples": 100,
    "uncertainty.seed": 7,
    "uncertainty.share": 0.95,
    "uncertainty.permeation_size": "30 %",
    "uncertainty.volume_below_gap": "30 %",
    "uncertainty.amplitude": "15 %",
    "uncertainty.k_inf": 0.012,
    "uncertainty.v_c": "20 %",
}
CONTROLLERS = ("adaptive", "nominal timer", "robust timer", "level (switch)")
PSI_SLACK = 0.02
THROUGHPUT_SHARE = 0.97
GOAL_PSI, GOAL_THROUGHPUT = 98, 95


def nominal_scenario(**overrides: Any) -> Scenario:
    """Rig A 160 mm, 3 s ramps, with the issue's sensors (and ``overrides``, dotted keys)."""
    raw = load_scenario(SCENARIO).raw
    return parse_scenario(apply_overrides(raw, {**SENSORS, **overrides}), source=str(SCENARIO.name))


def nominal_values(scenario: Scenario) -> dict[str, float]:
    """The nominal value of each spread parameter, in SI units."""
    return {
        "powder.permeation_size": scenario.powder.permeation_size_m,
        "hopper.volume_below_gap": scenario.hopper.hopper_volume_m3,
        "drive.amplitude": scenario.drive.amplitude_m,
        "vibration.k_inf": scenario.vibration.k_inf,
        "vibration.v_c": scenario.vibration.v_c,
    }


def draw_truths(n: int, seed: int = 12) -> list[dict[str, Any]]:
    """``n`` truths as overrides of the nominal scenario, drawn uniformly within the spreads."""
    rng = np.random.default_rng(seed)
    nominal = nominal_values(nominal_scenario())
    truths = []
    for i in range(n):
        truth: dict[str, Any] = {"sensors.seed": i + 1}
        for key, half, unit in SPREADS:
            value = nominal[key] * (1.0 + rng.uniform(-half, half))
            truth[key] = f"{value!r} {unit}" if unit else float(value)
        truths.append(truth)
    return truths


def robust_schedule(nominal: Scenario) -> tuple[float, float]:
    """(t_op, t_idle) that ``pulsectl tune`` recommends with the benchmark's [uncertainty]."""
    from pulsectl.analysis.tuning import tune_schedule

    scenario = parse_scenario(apply_overrides(nominal.raw, UNCERTAINTY), source="robust")
    result = tune_schedule(scenario, verify=False)
    if result.recommended is None or result.recommended.t_op_s is None:
        raise SystemExit(f"tune found no schedule: {result.message}")
    return result.recommended.t_op_s, result.recommended.t_idle_s


def make(kind: str, nominal: Scenario, robust: tuple[float, float] | None):
    """A fresh controller of ``kind`` built from the nominal scenario."""
    design = design_scenario(nominal)
    f = nominal.drive.frequency_hz
    if kind == "adaptive":
        return make_controller(
            parse_scenario(apply_overrides(nominal.raw, {"control.mode": "adaptive"})), design
        )
    if kind == "nominal timer":
        return PulseController("schedule", frequency_hz=f, t_op_s=design.t_op_s, t_idle_s=design.t_idle_s)
    if kind == "robust timer":
        assert robust is not None
        return PulseController("schedule", frequency_hz=f, t_op_s=robust[0], t_idle_s=robust[1])
    return PulseController("level", frequency_hz=f, level_switches=nominal.sensors.level_switches)


def run_truth(controller: Any, truth: Scenario, horizon_s: float) -> dict[str, Any]:
    """Run ``controller`` on the plant of ``truth`` for ``horizon_s``: per-cycle peaks and throughput.

    Returns a dict: ``peaks`` (peak Ψ of each cycle, the last one in progress), ``steady_max_psi``
    (from the third cycle on), ``steady_throughput_kg_s`` (from the third cycle's start),
    ``outlet_flow_kg_s`` (the truth's ṁ_II), ``cycles``, ``alarm``.
    """
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(truth), record=False)
    peaks: list[float] = []
    starts: list[tuple[float, float]] = []

    def on_cycle_start(now_s: float) -> None:
        peak = plant.take_peak_psi()
        if starts:
            peaks.append(peak)
        starts.append((now_s, plant.discharged_kg))

    # As the in-process loop runs it: the adaptive controller on the sampled sensors, a timer as it was.
    link = link_for(plant, controller)
    env.process(control_loop(env, controller, link, plant, on_cycle_start=on_cycle_start))
    env.run(until=horizon_s)
    peaks.append(plant.take_peak_psi())
    steady = peaks[2:] or [math.nan]
    t3, m3 = starts[2] if len(starts) > 2 else (horizon_s, plant.discharged_kg)
    throughput = (plant.discharged_kg - m3) / (horizon_s - t3) if horizon_s > t3 else math.nan
    true_flows = plant.flows
    return {
        "peaks": peaks,
        "steady_max_psi": max(steady),
        "steady_throughput_kg_s": throughput,
        "outlet_flow_kg_s": float(true_flows.outlet_flow(truth.drive.frequency_hz)),
        "cycles": controller.cycles,
        "alarm": controller.alarm,
        "drive_starts_per_h": 3600.0 * controller.cycles / horizon_s,
    }


def _one(args: tuple) -> dict[str, dict[str, Any]]:
    truth_overrides, horizon_s, robust = args
    nominal = nominal_scenario()
    truth = parse_scenario(apply_overrides(nominal.raw, truth_overrides), source="truth")
    return {kind: run_truth(make(kind, nominal, robust), truth, horizon_s) for kind in CONTROLLERS}


def judge(result: dict[str, Any], psi_max: float) -> tuple[bool, bool]:
    """(max Ψ within psi_max + 0.02 from the third cycle on, steady throughput >= 97 % of ṁ_II)."""
    psi_ok = result["steady_max_psi"] <= psi_max + PSI_SLACK
    thr = result["steady_throughput_kg_s"]
    return bool(psi_ok), bool(math.isfinite(thr) and thr >= THROUGHPUT_SHARE * result["outlet_flow_kg_s"])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--truths", type=int, default=100, help="number of truths drawn")
    p.add_argument("--seed", type=int, default=12, help="seed of the truths")
    p.add_argument("--horizon", type=float, default=1500.0, help="simulated time per truth and controller, s")
    p.add_argument("--workers", type=int, default=2, help="processes")
    p.add_argument("--check-goals", action="store_true", help="exit 1 unless the adaptive goals are met")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    before = load_line()
    t0 = time.perf_counter()
    nominal = nominal_scenario()
    robust = robust_schedule(nominal)
    design = design_scenario(nominal)
    t_tune = time.perf_counter() - t0
    truths = draw_truths(args.truths, args.seed)
    jobs = [(t, args.horizon, robust) for t in truths]
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(_one, jobs, chunksize=1)
    else:
        results = [_one(j) for j in jobs]
    wall = time.perf_counter() - t0
    psi_max = nominal.control.psi_max
    print(f"{args.truths} truths around {SCENARIO.name} (seed {args.seed}), {args.horizon:g} s each")
    print(
        f"nominal timer t_op {design.t_op_s:.1f} s, t_idle {design.t_idle_s:.1f} s; robust timer (tune, "
        f"[uncertainty] uniform) t_op {robust[0]:.1f} s, t_idle {robust[1]:.1f} s ({t_tune:.1f} s to tune)"
    )
    print()
    head = f"{'controller':<16} {'max Ψ <= ' + format(psi_max + PSI_SLACK, 'g'):>12} {'thr >= 97 %':>12}"
    print(f"{head} {'median thr/ṁ_II':>16} {'worst max Ψ':>12} {'starts/h':>9} {'alarms':>7}")
    counts = {}
    for kind in CONTROLLERS:
        rows = [r[kind] for r in results]
        verdicts = [judge(r, psi_max) for r in rows]
        n_psi, n_thr = sum(v[0] for v in verdicts), sum(v[1] for v in verdicts)
        counts[kind] = (n_psi, n_thr)
        ratio = np.median([r["steady_throughput_kg_s"] / r["outlet_flow_kg_s"] for r in rows])
        worst = max(r["steady_max_psi"] for r in rows)
        starts = np.median([r["drive_starts_per_h"] for r in rows])
        alarms = sum(r["alarm"] != "none" for r in rows)
        n = len(rows)
        print(
            f"{kind:<16} {f'{n_psi}/{n}':>12} {f'{n_thr}/{n}':>12} {ratio:>16.3f} {worst:>12.3f} "
            f"{starts:>9.0f} {alarms:>7}"
        )
    print()
    print(f"wall time {wall:.1f} s on {args.workers} workers; {before} (before), {load_line()} (after)")
    n_psi, n_thr = counts["adaptive"]
    scale = 100.0 / max(args.truths, 1)
    goals = [
        Goal("adaptive max Ψ within psi_max + 0.02 (per 100 truths)", n_psi * scale, GOAL_PSI, digits=0),
        Goal(
            "adaptive steady throughput >= 97 % of ṁ_II (per 100 truths)",
            n_thr * scale,
            GOAL_THROUGHPUT,
            digits=0,
        ),
    ]
    text, ok = report(goals)
    print(text)
    return 0 if ok or not args.check_goals else 1


if __name__ == "__main__":
    sys.exit(main())
