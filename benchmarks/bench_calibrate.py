"""Benchmark of ``pulsectl calibrate``: fit time and model evaluations for a trace, steady flows, the paper.

Three fits of rig A (scenarios/rig_a_gap160.toml). Two on data simulated by pulsectl itself from a
hidden d_eff (``powder.permeation_size``) with Gaussian sensor noise:

- **load-cell trace**: a full discharge (silo full to empty) through the event-driven plant,
  sampled every ``--trace-interval`` s, noise ``--trace-noise`` kg; each model evaluation is one
  whole run of :class:`pulsectl.simulation.run.Simulation`;
- **steady flows**: ``--rows`` gap widths from 60 to 250 mm at 25 Hz x 1 mm with the realised gap
  velocity and the outlet mass flow, noise ``--flow-noise`` relative; each evaluation is the
  broadcast closed form over all rows;

and the **paper's data set** of rig A (scenarios/data/paper: Fig. 6 velocities, the measured pulse
times, the bridging threshold), fitting the three keys of docs/validation.md §6; each evaluation
is the closed form over the three files. Its time is also given against one ``pulsectl design``
of the scenario (the closed form once, the mean of 200), measured in the same run.

The three fits and the designs run interleaved, ``--repeat`` rounds (:func:`_goals.paired_rounds`),
so that the ratio of each round compares runs made under the same load.

Usage::

    python benchmarks/bench_calibrate.py [--hidden-um 38] [--trace-interval 2] [--rows 26] [--repeat 3]

Prints, per fit, the wall time as min, median and spread over the rounds, the number of model
evaluations, the time per evaluation (of the median), and the fitted value against the hidden one
in standard errors; the paper fit's time over one design per round (paired) as min, median and
spread; the load average before and after. Goals: the trace fit within 10 s, the steady-flow fit
within 1 s and the paper's data set within 5 s on one core, each judged on the median of the
rounds. Exit status 0 if the two synthetic fits recover the hidden value within 3 standard errors (and, with
``--check-goals``, the goals are met), 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, Spread, load_line, paired_ratio, paired_rounds, report

from pulsectl.analysis import calibration as cal
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[1]
GOAL_TRACE_S = 10.0
GOAL_STEADY_S = 1.0
GOAL_PAPER_S = 5.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "rig_a_gap160.toml"), help="scenario file")
    p.add_argument("--hidden-um", type=float, default=38.0, help="hidden permeation size d_eff, in µm")
    p.add_argument("--trace-interval", type=float, default=2.0, help="load-cell sampling interval, in s")
    p.add_argument("--trace-noise", type=float, default=0.5, help="load-cell noise σ, in kg")
    p.add_argument("--rows", type=int, default=26, help="gap widths of the steady-flow data set")
    p.add_argument("--flow-noise", type=float, default=0.03, help="relative σ of the steady flows")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--repeat", type=int, default=3, help="interleaved rounds of the fits and the designs")
    p.add_argument("--check-goals", action="store_true", help="exit 1 unless the goals are met")
    return p


def fit(scenario, data: cal.DataSet, hidden_m: float) -> tuple[float, cal.CalibrationResult]:
    start = time.perf_counter()
    result = cal.calibrate(scenario, [data], cal.parse_fit(["powder.permeation_size"]))
    return time.perf_counter() - start, result


class _PaperRun:
    def __init__(self, datasets, result) -> None:
        self.datasets, self.result = datasets, result


def paper_fit(folder: Path):
    """The fit of docs/validation.md §6 on rig A's paper files and one design of its scenario.

    Two callables: the fit (wall time, the run) and one design (wall time, the mean of 200).
    """
    from pulsectl.report.paper_fit import FIT_KEYS, RIG_FILES, data_files
    from pulsectl.scenario.adapters import design_scenario

    scenario = load_scenario(folder / RIG_FILES["A"])
    datasets = [cal.read_data(p, scenario) for p in data_files(folder, "A")]

    def one_design() -> float:
        repeats = 200
        start = time.perf_counter()
        for _ in range(repeats):
            design_scenario(scenario)
        return (time.perf_counter() - start) / repeats

    def the_fit() -> tuple[float, _PaperRun]:
        start = time.perf_counter()
        result = cal.calibrate(scenario, datasets, cal.parse_fit([",".join(FIT_KEYS)]))
        return time.perf_counter() - start, _PaperRun(datasets, result)

    return the_fit, one_design


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"need --repeat >= 1, got {args.repeat}")
    scenario = load_scenario(args.scenario)
    keys = cal.parse_fit(["powder.permeation_size"])
    hidden_m = args.hidden_um * 1e-6
    truth = cal.with_values(scenario, keys, [hidden_m], source="hidden")
    rng = np.random.default_rng(args.seed)

    # A full discharge: run once to find where the silo is empty, then sample to there.
    horizon = Simulation(truth).run().trace["t_s"][-1]
    t = np.arange(0.0, horizon, args.trace_interval)
    probe = cal.DataSet(
        "trace", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": t}, ("load_cell_mass_kg",)
    )
    mass = cal.trace_model(truth, probe)["load_cell_mass_kg"] + rng.normal(0.0, args.trace_noise, t.size)
    trace = cal.DataSet(
        "trace", "load_cell_trace", {"t_s": t, "load_cell_mass_kg": mass}, ("load_cell_mass_kg",)
    )

    gaps = np.linspace(0.06, 0.25, args.rows)
    base = {
        "gap_width_m": gaps,
        "frequency_hz": np.full(args.rows, 25.0),
        "amplitude_m": np.full(args.rows, 1e-3),
    }
    exact = cal.row_model(truth, base)
    noisy = {
        m: exact[m] * (1 + args.flow_noise * rng.standard_normal(args.rows))
        for m in ("gap_velocity_m_s", "outlet_mass_flow_kg_s")
    }
    steady = cal.DataSet("steady", "steady_flows", {**base, **noisy}, tuple(noisy))

    synthetic = {"load-cell trace": (trace, GOAL_TRACE_S), "steady flows": (steady, GOAL_STEADY_S)}
    the_paper_fit, one_design = paper_fit(ROOT / "scenarios")
    results: dict[str, list] = {name: [] for name in (*synthetic, "paper data set")}

    def timed_fit(name: str):
        def run() -> float:
            if name == "paper data set":
                seconds, r = the_paper_fit()
            else:
                seconds, r = fit(scenario, synthetic[name][0], hidden_m)
            results[name].append(r)
            return seconds

        return run

    print(f"{load_line()} (before)")
    times = paired_rounds(
        {**{name: timed_fit(name) for name in results}, "one design": one_design}, args.repeat
    )
    goals, ok = [], True
    for name, (data, limit) in synthetic.items():
        seconds = times[name]
        for r in results[name]:  # every round's answer is checked, not only the one printed
            ok &= abs((r.values[0] - hidden_m) / r.std_errors[0]) < 3.0
        r = results[name][-1]
        off = (r.values[0] - hidden_m) / r.std_errors[0]
        print(
            f"{name}: {data.n} rows, {r.evaluations} model evaluations in {seconds.text(' s', 2)} "
            f"({seconds.median / r.evaluations * 1e3:.1f} ms each); d_eff {r.values[0] * 1e6:.3f} ± "
            f"{r.std_errors[0] * 1e6:.2g} µm against hidden {args.hidden_um:g} µm ({off:+.2f} σ)"
        )
        goals.append(
            Goal(
                f"{name} fit time (median)",
                seconds.median,
                limit,
                unit=" s",
                digits=2,
                higher_is_better=False,
            )
        )
    seconds, r, per_design = times["paper data set"], results["paper data set"][-1], times["one design"]
    print(
        f"paper data set: {sum(d.n for d in r.datasets)} rows in {len(r.datasets)} files, "
        f"{r.result.evaluations} model evaluations in {seconds.text(' s', 2)} "
        f"({seconds.median / r.result.evaluations * 1e3:.1f} ms each); "
        + ", ".join(
            f"{k.key} {v:.4g} ± {e:.2g}"
            for k, v, e in zip(r.result.keys, r.result.values, r.result.std_errors, strict=True)
        )
    )
    print(f"  one design: {Spread(tuple(t * 1e3 for t in per_design.values)).text(' ms', 2)}")
    print(f"  paper fit / one design, paired: {paired_ratio(seconds, per_design).text('x', 0)}")
    print(f"{load_line()} (after)")
    goals.append(
        Goal(
            "paper data set fit time (median)",
            seconds.median,
            GOAL_PAPER_S,
            unit=" s",
            digits=2,
            higher_is_better=False,
        )
    )
    text, met = report(goals)
    print(text)
    if not ok:
        print("a fit missed the hidden value by 3 standard errors or more")
        return 1
    return 0 if met or not args.check_goals else 1


if __name__ == "__main__":
    raise SystemExit(main())
