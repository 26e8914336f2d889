"""Coverage of ``pulsectl calibrate``'s ±2 SE intervals on synthetic rigs recorded by realistic loggers.

Each rig draws d_eff (``powder.permeation_size``) and the volume below the gap from the
``[uncertainty]`` spreads of rig A (scenarios/rig_a_gap160_ramps3s_uncertain.toml: 30 % each, a
normal distribution), runs the event-driven plant on its 20 s / 60 s timer for ``--horizon`` s
from a full silo, and is recorded by every logger kind of :data:`LOGGERS`: a load-cell trace at
1 s or 0.1 s, Gaussian noise drawn per rig in 0.2-1 kg, 0.1 kg resolution, the drive state logged
(on the logger's grid) or not, with or without cycle times (t_op, t_idle at four gaps, σ 1 s / 2 s).
Each record is fitted from the shipped scenario (scenarios/rig_a_gap160.toml with that timer
written out), both keys fitted (where the data cannot give V, the fit says so and gives it no
standard error; coverage counts the fits that give one). The other spreads of
``[uncertainty]`` (amplitude, k_inf, v_c) are held at the scenario's values: the fit does not
fit them, and the bias they cause is a model error, not a question of the error bars.

Prints, per logger kind and fitted key: fits, those with a standard error, the share of their ±2 SE
intervals that cover the truth, the median |z| = |fitted − truth|/SE, the fits beyond 4 SE (and of
them those without a warning that explains why), the fits with a misfit and with an
identifiability warning, and the time and model evaluations per fit. Goals,
for every logger kind and key: coverage 90-98 % and no fit beyond 4 SE without a warning. Fits
run in a process pool (``--workers``); ``--quick`` is the suite's smoke test (a few rigs).

Usage::

    python benchmarks/bench_calibrate_coverage.py [--rigs 200] [--workers 2] [--horizon 480]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, load_line, report

from pulsectl.analysis import calibration as cal
from pulsectl.analysis.parallel import make_runner
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "rig_a_gap160.toml"
SPREADS = ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"
#: The rig's timer (Eqs. 33-34 of the shipped scenario, 19.6 s / 59.8 s, as an operator sets it).
TIMER = {"control.t_op": "20 s", "control.t_idle": "60 s"}
DRAWN = ("permeation_size", "volume_below_gap")
KEY_OF = {"permeation_size": "powder.permeation_size", "volume_below_gap": "hopper.volume_below_gap"}
CYCLE_GAPS_M = np.array([0.14, 0.16, 0.2, 0.25])
CYCLE_SIGMA_S = (1.0, 2.0)
RESOLUTION_KG = 0.1
NOISE_KG = (0.2, 1.0)
COVERAGE_GOAL = (90.0, 98.0)


@dataclass(frozen=True)
class Logger:
    """How a rig is recorded: sample interval, drive state logged, cycle times measured."""

    name: str
    interval_s: float
    drive_logged: bool
    cycle_times: bool

    #: Both keys in every fit: where the data cannot give V (a hopper that never runs empty, no
    #: cycle times), the fit says so and reports no standard error for it.
    keys = ("powder.permeation_size", "hopper.volume_below_gap")


#: Three kinds span the issue's loggers: 1 s and 0.1 s samples, the drive state logged or not,
#: with and without cycle times (noise 0.2-1 kg and 0.1 kg resolution in all).
LOGGERS = (
    Logger("1 s, drive logged", 1.0, True, False),
    Logger("0.1 s, no drive, cycle times", 0.1, False, True),
    Logger("1 s, no drive, cycle times", 1.0, False, True),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--rigs", type=int, default=200, help="synthetic rigs (each recorded by every logger)")
    p.add_argument("--horizon", type=float, default=480.0, help="seconds of trace from a full silo")
    p.add_argument("--workers", type=int, default=2, help="processes of the pool (1: in this process)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rigs and their noise")
    p.add_argument("--quick", action="store_true", help="the suite's smoke test: 3 rigs, 200 s")
    p.add_argument("--check-goals", action="store_true", help="exit 1 unless every goal is met")
    return p


def fitting_scenario():
    """The shipped scenario with the rig's timer written out (the same timer in the rig and the model)."""
    shipped = load_scenario(SHIPPED)
    return parse_scenario(apply_overrides(shipped.raw, TIMER, source=str(SHIPPED)), source=str(SHIPPED))


def draw_truths(rigs: int, seed: int) -> list[dict[str, float]]:
    """Each rig's d_eff and V from the spreads of rig A's ``[uncertainty]`` (relative, normal)."""
    base = fitting_scenario()
    spreads = {s.name: s for s in load_scenario(SPREADS).uncertainty.spreads}
    rng = np.random.default_rng(seed)
    truths = []
    for _ in range(rigs):
        truth = {}
        for name in DRAWN:
            key = KEY_OF[name]
            nominal = cal.key_value(base, key)
            s = spreads[name]
            sd = s.spread * nominal if s.relative else s.spread
            truth[key] = float(np.clip(nominal + sd * rng.standard_normal(), 0.3 * nominal, 3.0 * nominal))
        truths.append(truth)
    return truths


def record(truth: dict[str, float], logger: Logger, horizon_s: float, seed: int):
    """The data sets a logger records of the rig with ``truth``: a trace, and cycle times if it has them."""
    base = fitting_scenario()
    keys = cal.parse_fit([",".join(truth)])
    rig = cal.with_values(base, keys, list(truth.values()), source="rig")
    rng = np.random.default_rng(seed)
    run = Simulation(rig, until_s=horizon_s, sample_interval_s=horizon_s).run().trace
    ts = run["t_s"]
    keep = np.r_[ts[1:] > ts[:-1], True]
    t = np.arange(0.0, horizon_s, logger.interval_s)
    exact = np.interp(t, ts[keep], (run["silo_mass_kg"] + run["hopper_mass_kg"])[keep])
    noise = rng.uniform(*NOISE_KG)
    mass = np.round((exact + rng.normal(0.0, noise, t.size)) / RESOLUTION_KG) * RESOLUTION_KG
    cols = {"t_s": t, "load_cell_mass_kg": mass}
    if logger.drive_logged:
        # The state at each sample: the last row at or before it (the logger's grid, not the edges).
        last = np.searchsorted(ts, t, side="right") - 1
        cols["drive_on"] = (run["frequency_hz"][last] > 0).astype(float)
    data = [cal.DataSet("trace.csv", "load_cell_trace", cols, ("load_cell_mass_kg",))]
    if logger.cycle_times:
        exact_c = cal.row_model(rig, {"gap_width_m": CYCLE_GAPS_M})
        c = {
            "gap_width_m": CYCLE_GAPS_M,
            "t_op_s": exact_c["t_op_s"] + rng.normal(0.0, CYCLE_SIGMA_S[0], CYCLE_GAPS_M.size),
            "t_idle_s": exact_c["t_idle_s"] + rng.normal(0.0, CYCLE_SIGMA_S[1], CYCLE_GAPS_M.size),
        }
        data.append(cal.DataSet("cycles.csv", "cycle_times", c, ("t_op_s", "t_idle_s")))
    return data, noise


def fit_one(rig: int, logger_index: int, truth: dict[str, float], horizon_s: float, seed: int) -> dict:
    """One record fitted: per key the value, SE and z, the warnings, the cost."""
    logger = LOGGERS[logger_index]
    data, noise = record(truth, logger, horizon_s, seed)
    start = time.perf_counter()
    r = cal.calibrate(fitting_scenario(), data, cal.parse_fit([",".join(logger.keys)]))
    seconds = time.perf_counter() - start
    out = {"rig": rig, "logger": logger.name, "seconds": seconds, "evaluations": r.evaluations}
    out["warnings"] = list(r.warnings)
    out["noise"] = noise
    out["keys"] = {}
    for i, k in enumerate(r.keys):
        se = None if r.std_errors is None else float(r.std_errors[i])
        out["keys"][k.key] = {"value": float(r.values[i]), "se": se, "truth": truth[k.key]}
    return out


def _kind(warning: str) -> str:
    """The class of a warning, for the table: misfit, identifiability, bound, other."""
    for prefix, name in (("misfit", "misfit"), ("not identifiable", "ident"), ("at bound", "bound")):
        if warning.startswith(prefix):
            return name
    return "other"


def table(results: list[dict]) -> tuple[str, list[Goal]]:
    """The coverage table and its goals (coverage among the fits that give the key a standard error)."""
    head = (
        f"{'logger':30} {'key':24} {'fits':>4} {'SE':>4} {'±2SE cover':>10} {'med |z|':>7} {'>4SE':>4} "
        f"{'unwarned':>8} {'misfit':>6} {'ident':>5} {'s/fit':>6} {'evals':>5}"
    )
    lines, goals = [head], []
    for logger in LOGGERS:
        mine = [r for r in results if r["logger"] == logger.name]
        for key in logger.keys:
            z, beyond, unwarned = [], 0, 0
            for r in mine:
                k = r["keys"][key]
                se = k["se"]
                if not (se is not None and math.isfinite(se) and se > 0):
                    continue  # no standard error: the fit warned that the data do not give it
                zz = abs(k["value"] - k["truth"]) / se
                z.append(zz)
                if zz > 4:
                    beyond += 1
                    unwarned += not r["warnings"]
            z = np.array(z)
            cover = 100.0 * float(np.mean(z <= 2.0)) if z.size else 0.0
            misfit = sum(any(_kind(w) == "misfit" for w in r["warnings"]) for r in mine)
            ident = sum(any(_kind(w) == "ident" for w in r["warnings"]) for r in mine)
            secs = float(np.mean([r["seconds"] for r in mine])) if mine else 0.0
            evals = float(np.mean([r["evaluations"] for r in mine])) if mine else 0.0
            med = float(np.median(z)) if z.size else math.nan
            lines.append(
                f"{logger.name:30} {key:24} {len(mine):>4} {z.size:>4} {cover:>9.1f}% {med:>7.2f} "
                f"{beyond:>4} {unwarned:>8} {misfit:>6} {ident:>5} {secs:>6.2f} {evals:>5.0f}"
            )
            label = f"{logger.name}, {key}"
            goals.append(Goal(f"{label} ±2 SE coverage", cover, COVERAGE_GOAL[0], unit=" %", digits=1))
            goals.append(
                Goal(
                    f"{label} ±2 SE coverage",
                    cover,
                    COVERAGE_GOAL[1],
                    unit=" %",
                    digits=1,
                    higher_is_better=False,
                )
            )
            goals.append(
                Goal(
                    f"{label} fits beyond 4 SE without a warning",
                    unwarned,
                    0,
                    digits=0,
                    higher_is_better=False,
                )
            )
    return "\n".join(lines), goals


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rigs, horizon = (3, 200.0) if args.quick else (args.rigs, args.horizon)
    truths = draw_truths(rigs, args.seed)
    tasks = [
        (i, j, truths[i], horizon, args.seed * 100003 + i * len(LOGGERS) + j)
        for i in range(rigs)
        for j in range(len(LOGGERS))
    ]
    before = load_line()
    start = time.perf_counter()
    with make_runner(args.workers) as runner:
        results = runner.map(fit_one, tasks, desc="fits")
    wall = time.perf_counter() - start
    text, goals = table(results)
    print(
        f"{rigs} rigs x {len(LOGGERS)} loggers = {len(results)} fits of {horizon:g} s traces in {wall:.1f} s "
        f"on {args.workers} workers; {before} (before), {load_line()} (after)"
    )
    print(text)
    verdicts, met = report(goals)
    print(verdicts)
    return 0 if met or not args.check_goals else 1


if __name__ == "__main__":
    raise SystemExit(main())
