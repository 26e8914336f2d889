"""Fault campaign: every plant-side fault against the adaptive, schedule and level modes (issue 19).

The plant is rig A's 160 mm gap with 3 s ramps and the sensors a plant has
(``scenarios/rig_a_gap160_ramps3s_uncertain.toml``: load cells 0.5 kg noise, 0.1 kg
resolution, one level switch at Ψ = 0.4, no level probe); the truths are the first ``--truths``
(default 20) of the 100 that ``pulsectl simulate --truths 100`` draws from its ``[uncertainty]``
(:func:`pulsectl.analysis.truths.draw_truths`, the scenario's seed). Every controller is built
from the nominal scenario, every plant from its truth, in simulated time and in process (the
adaptive controller on the sampled sensors, as the CAN plant node sends them).

Each (mode, truth) runs healthy, and with each fault of :data:`FAULTS` starting at each of
:data:`START_TIMES` (``[faults] plant``, :mod:`plant_model.faults`). Per (mode, fault) the table
gives: the share of runs whose controller raised an alarm (detected), the median and largest time
from the fault's start to the alarm, the largest Ψ after the fault's start, the most seconds
vibrated with Ψ > psi_max after it, and the overfills nobody detected: runs whose Ψ after the
start exceeded both psi_max and the healthy run's peak after the same start by :data:`PSI_TOL`,
and no alarm was raised. (A timer that overfills a truth healthy does so with the fault too: that is
the timer's, not the fault's, and the healthy row shows it.)

Goals: no (mode, fault) with an undetected overfill; no healthy run with an alarm.

Usage::

    python benchmarks/bench_faults.py [--truths 20] [--horizon 900] [--workers 2] [--quick]

``--quick``: two truths, two start times, a 400 s horizon (the suite's smoke test). Exit status
1 with ``--check-goals`` where a goal is not met, else 0.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import simpy

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _goals import Goal, report

from plant_model.plant import HopperPlant
from pulsectl.analysis.parallel import make_runner
from pulsectl.analysis.truths import draw_truths, truth_values
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.control.link import control_loop, link_for
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.load import load_scenario
from pulsectl.scenario.settings import Scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"
MODES = ("adaptive", "schedule", "level")
#: Every kind of plant fault, with the value it is tried at (SI units).
FAULTS = (
    "load_cells:stuck",
    "load_cells:offset=-50",
    "load_cells:gain=0.5",
    "load_cells:drift=-0.333",  # -20 kg/min
    "load_cells:noise=5",
    "load_cells:spikes=50",
    "level_switch:stuck_on",
    "level_switch:stuck_off",
    "level_switch:flicker=1",
    "drive:no_stop",
    "drive:no_start",
    "drive:slow_ramp=4",
)
#: When each fault starts, s of simulated time: at the start (in the learning cycles) and later.
START_TIMES = (0.0, 150.0, 300.0, 450.0, 600.0)
#: Ψ above psi_max by more than this counts as an overfill (bench_adaptive's criterion).
PSI_TOL = 0.02


class _Watched:
    """A controller, and the simulated time of the first alarm: its own or its loop's guard's (the
    drive not obeying is the guard's, :mod:`pulsectl.control.guard`)."""

    def __init__(self, controller: Any, env: simpy.Environment) -> None:
        self._c, self._env = controller, env
        self.link: Any = None
        self.alarm_s: float | None = None

    @property
    def seen_alarm(self) -> str:
        """The loop's alarm: the guard's (which falls back on the controller's :attr:`alarm`)."""
        guard = getattr(self.link, "guard", None)
        return self._c.alarm if guard is None else guard.alarm

    def _note(self) -> None:
        if self.alarm_s is None and self.seen_alarm != "none":
            self.alarm_s = float(self._env.now)

    def update(self, now_s: float, observation: Any):
        command = self._c.update(now_s, observation)
        self._note()
        return command

    def stop(self, reason: str):
        command = self._c.stop(reason)
        self._note()
        return command

    def __getattr__(self, name: str) -> Any:
        return getattr(self._c, name)


def run_one(
    truth: Scenario, mode: str, fault: str | None, start_s: float, horizon_s: float
) -> dict[str, Any]:
    """One run: the scenario (a truth put in), a mode, a fault (or None) from ``start_s``."""
    changes: dict[str, Any] = {"control.mode": mode}
    if fault is not None:
        changes["faults.plant"] = [f"{fault}@{start_s:g}"]
    scenario = truth.with_values(changes, source="campaign")
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(scenario), record=False)
    controller = _Watched(make_controller(scenario, design_scenario(scenario)), env)
    marks: dict[str, float] = {}

    def mark():
        yield env.timeout(start_s)
        plant.take_peak_psi()  # the peak after the start, from here
        marks["above"] = plant.time_above_psi_max_vibrating_s

    env.process(mark())
    controller.link = link_for(plant, controller._c)
    env.process(control_loop(env, controller, controller.link, plant))
    env.run(until=horizon_s)
    peak = plant.take_peak_psi() if start_s < horizon_s else math.nan
    return {
        "mode": mode,
        "fault": fault or "healthy",
        "start_s": start_s,
        "alarm": controller.seen_alarm,
        "detect_s": None if controller.alarm_s is None else controller.alarm_s - start_s,
        "peak_psi": peak,
        "above_s": plant.time_above_psi_max_vibrating_s - marks.get("above", 0.0),
        "psi_max": scenario.control.psi_max,
        "reason": controller.reason,
        # The longest a start may go without the switch rising before the controller alarms.
        "fill_bound_s": getattr(controller._c, "switch_deadline_s", None) or controller.max_operation_s,
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--truths", type=int, default=20, help="the first N of simulate --truths 100's truths")
    p.add_argument("--horizon", type=float, default=900.0, help="simulated seconds a run lasts")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    p.add_argument("--quick", action="store_true", help="2 truths, 2 start times, 400 s: a smoke test")
    p.add_argument("--check-goals", action="store_true", help="exit 1 unless both goals are met")
    return p


def table(rows: list[dict[str, Any]]) -> tuple[str, int, int]:
    """The campaign's table; (text, undetected overfills, healthy runs with an alarm)."""
    healthy = {(r["mode"], r["truth"], r["start_s"]): r for r in rows if r["fault"] == "healthy"}
    lines = [
        f"{'mode':9} {'fault':24} {'runs':>4} {'detected':>8} {'t_det p50':>9} {'t_det max':>9} "
        f"{'max Ψ':>6} {'s > Ψmax':>8} {'undetected overfills':>20}"
    ]
    undetected_total = false_alarms = 0
    for mode in MODES:
        for fault in ("healthy", *FAULTS):
            group = [r for r in rows if r["mode"] == mode and r["fault"] == fault]
            if not group:
                continue
            detected = [r for r in group if r["alarm"] != "none"]
            times = [r["detect_s"] for r in detected if r["detect_s"] is not None]
            undetected = 0
            for r in group:
                base = healthy.get((mode, r["truth"], r["start_s"]))
                # Above psi_max and above what the healthy run of this truth reached after the start.
                reference = max(r["psi_max"], base["peak_psi"] if base is not None else 0.0)
                over = r["peak_psi"] > reference + PSI_TOL
                if fault != "healthy" and over and r["alarm"] == "none":
                    undetected += 1
            if fault == "healthy":
                false_alarms += len(detected)
            undetected_total += undetected
            p50 = f"{statistics.median(times):9.1f}" if times else f"{'-':>9}"
            tmax = f"{max(times):9.1f}" if times else f"{'-':>9}"
            lines.append(
                f"{mode:9} {fault:24} {len(group):4d} {len(detected) / len(group):8.0%} {p50} {tmax} "
                f"{max(r['peak_psi'] for r in group):6.3f} {max(r['above_s'] for r in group):8.1f} "
                f"{undetected:20d}"
            )
    return "\n".join(lines), undetected_total, false_alarms


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    n_truths, horizon, starts = args.truths, args.horizon, START_TIMES
    if args.quick:
        n_truths, horizon, starts = 2, 400.0, (0.0, 300.0)
    nominal = load_scenario(SCENARIO)
    draws = draw_truths(nominal, 100)
    tables = [nominal.with_values(truth_values(draws, i)) for i in range(n_truths)]
    tasks, meta = [], []
    for mode in MODES:
        for i, data in enumerate(tables):
            for start in starts:
                for fault in (None, *FAULTS):
                    tasks.append((data, mode, fault, start, horizon))
                    meta.append(i + 1)
    t0 = time.perf_counter()
    with make_runner(args.workers, None) as runner:
        results = runner.map(run_one, tasks, desc="runs")
        where = runner.describe()
    wall = time.perf_counter() - t0
    rows = [{**r, "truth": i} for r, i in zip(results, meta, strict=True)]
    text, undetected, false_alarms = table(rows)
    print(
        f"fault campaign: {len(rows)} runs ({len(MODES)} modes x {n_truths} truths x {len(starts)} start "
        f"times x {len(FAULTS)} faults and healthy), {horizon:g} s each, {wall:.0f} s wall on {where}"
    )
    print(f"start times {', '.join(f'{s:g}' for s in starts)} s; overfill: Ψ > psi_max + {PSI_TOL:g}")
    print()
    print(text)
    print()
    goals = [
        Goal("undetected overfills caused by a fault", undetected, 0, digits=0, higher_is_better=False),
        Goal("healthy runs with an alarm", false_alarms, 0, digits=0, higher_is_better=False),
    ]
    lines, ok = report(goals)
    print(lines)
    return 0 if ok or not args.check_goals else 1


if __name__ == "__main__":
    sys.exit(main())
