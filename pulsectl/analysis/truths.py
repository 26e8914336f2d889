"""A batch of plants that differ from the lab sheet: truths drawn from ``[uncertainty]``, each simulated.

``pulsectl simulate SCENARIO --truths N [--seed S]`` draws N parameter sets from the
scenario's ``[uncertainty]`` section (:func:`pulsectl.analysis.uncertainty.sample_parameters`,
the draws ``pulsectl tune`` makes, reproducible by seed), makes each the ``[truth]`` of the
scenario (its SI values set by :meth:`Scenario.with_values`, so each truth obeys every rule of
a file) and runs the scenario's own controller, designed on the nominal values, on each
plant: in-process, or on a process pool or Dask (:mod:`pulsectl.analysis.parallel`), the
truths whose closed-form discharge is longest started first.

A run keeps no trace: its rows and events go to a :class:`~pulsectl.simulation.run.NullRecorder`
and its summary comes from running aggregates, so a batch holds one row of numbers per
truth (:class:`TruthRow`), whatever the length of the runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pulsectl.analysis.parallel import Interrupted, Runner
from pulsectl.analysis.uncertainty import ParameterSamples, sample_parameters
from pulsectl.errors import ScenarioError
from pulsectl.scenario.adapters import true_design
from pulsectl.scenario.settings import UNCERTAIN_PARAMETERS, Scenario
from pulsectl.simulation.run import NullRecorder, Simulation

__all__ = ["TruthBatch", "TruthRow", "draw_truths", "run_truth", "simulate_truths", "truth_values"]

#: A cycle's peak may exceed psi_max by this much and still count as within it (round-off).
PSI_TOL = 1e-9
#: The first cycle that counts for ``max_psi_from_cycle_3``: a controller's start-up is the first two.
STEADY_FROM_CYCLE = 3


@dataclass(frozen=True)
class TruthRow:
    """One drawn truth and what the scenario's controller did on it (SI units).

    ``throughput_ratio`` is the run's mean throughput over the truth's ṁ_II (None where that is
    0); ``within_psi_max`` whether max Ψ stayed <= psi_max in every cycle;
    ``max_psi_from_cycle_3`` the largest cycle peak from the third cycle on (None before it).
    """

    index: int
    parameters: dict[str, float]
    status: str
    duration_s: float
    cycles: int
    max_psi: float
    max_psi_from_cycle_3: float | None
    within_psi_max: bool
    time_above_psi_max_vibrating_s: float
    mean_throughput_kg_s: float
    true_outlet_mass_flow_kg_s: float
    throughput_ratio: float | None
    true_t_op_s: float | None
    true_t_idle_s: float | None

    #: The CSV's columns after the parameters (which come first, by name).
    COLUMNS = (
        "status",
        "duration_s",
        "cycles",
        "max_psi",
        "max_psi_from_cycle_3",
        "within_psi_max",
        "time_above_psi_max_vibrating_s",
        "mean_throughput_kg_s",
        "true_outlet_mass_flow_kg_s",
        "throughput_ratio",
        "true_t_op_s",
        "true_t_idle_s",
    )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class TruthBatch:
    """The truths of a batch, in draw order, and what they add up to (:meth:`summary`).

    ``status`` is ``"ok"``, or ``"interrupted"`` (Ctrl-C or SIGTERM): then ``rows`` holds the
    truths that finished, of the ``len(draws)`` drawn.
    """

    scenario: Scenario
    draws: ParameterSamples
    rows: tuple[TruthRow, ...]
    until_s: float | None
    status: str = "ok"

    @property
    def psi_max(self) -> float:
        return self.scenario.control.psi_max

    def summary(self) -> dict[str, Any]:
        """Counts and spreads over the truths: max Ψ, throughput over the true ṁ_II, passes."""
        rows = self.rows
        max_psi = np.array([r.max_psi for r in rows])
        ratios = np.array([r.throughput_ratio for r in rows if r.throughput_ratio is not None])
        return {
            "scenario": self.scenario.name,
            "source": self.scenario.source,
            "mode": self.scenario.control.mode,
            "status": self.status,
            "truths": len(rows),
            "truths_drawn": len(self.draws),
            "seed": self.draws.seed,
            "distribution": self.draws.distribution,
            "until_s": self.until_s,
            "psi_max": self.psi_max,
            "within_psi_max": sum(r.within_psi_max for r in rows),
            "max_psi": _spread(max_psi),
            "throughput_ratio": _spread(ratios),
            "parameters": self.draws.summary(),
        }

    def csv_columns(self) -> list[str]:
        return ["truth", *self.draws.names, *TruthRow.COLUMNS]

    def csv_rows(self) -> list[list[Any]]:
        return [
            [
                r.index,
                *(r.parameters[n] for n in self.draws.names),
                *(getattr(r, c) for c in TruthRow.COLUMNS),
            ]
            for r in self.rows
        ]

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary(), "truths": [r.to_dict() for r in self.rows]}


def _spread(x: np.ndarray) -> dict[str, float | None]:
    """Mean, min, p5, p95 and max of ``x`` (None for each where it is empty)."""
    if x.size == 0:
        return dict.fromkeys(("mean", "min", "p5", "p95", "max"))
    return {
        "mean": float(np.mean(x)),
        "min": float(np.min(x)),
        "p5": float(np.percentile(x, 5)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def draw_truths(scenario: Scenario, n: int, *, seed: int | None = None) -> ParameterSamples:
    """N parameter sets of the scenario's ``[uncertainty]`` (its seed, or ``seed``), as ``tune`` draws them.

    Raises
    ------
    ScenarioError
        Without an ``[uncertainty]`` section (there is nothing to draw from), or for ``n < 1``.
    """
    u = scenario.uncertainty
    if u is None:
        raise ScenarioError(
            f"{scenario.source}: --truths draws from an [uncertainty] section, and the scenario has none "
            "(give the spreads of the parameters to vary there: scenarios/README.md)"
        )
    if seed is not None:
        scenario = dataclasses.replace(scenario, uncertainty=dataclasses.replace(u, seed=seed))
    draws = sample_parameters(scenario, samples=n)
    if draws is None:  # not reached: the section is there
        raise ScenarioError(f"{scenario.source}: [uncertainty] gave no parameter sets")
    return draws


def truth_values(draws: ParameterSamples, i: int) -> dict[str, float]:
    """The ``[truth]`` keys of draw ``i`` in SI, for :meth:`Scenario.with_values`:
    ``{"truth.powder.porosity": 0.71, "truth.hopper.volume_below_gap": 0.0412, ...}``.

    >>> from pulsectl.scenario.load import load_scenario
    >>> base = load_scenario("scenarios/rig_a_gap160.toml")
    >>> s = base.with_values({"uncertainty.volume_below_gap": "10 %"})
    >>> draws = draw_truths(s, 3, seed=1)
    >>> truth_values(draws, 0) == {"truth.hopper.volume_below_gap": float(draws.values[0, 0])}
    True
    """
    return {
        f"truth.{UNCERTAIN_PARAMETERS[name].section}.{name}": float(value)
        for name, value in zip(draws.names, draws.values[i], strict=True)
    }


def run_truth(
    scenario: Scenario, index: int, parameters: dict[str, float], until_s: float | None
) -> TruthRow:
    """Run the scenario's controller on its plant (its ``[truth]``), keeping no trace.

    A module-level function of picklable arguments: what a worker of a pool or a Dask cluster runs.
    """
    # Peaks are exact from the event rows alone (Ψ is monotone between events): no sample ticks.
    sim = Simulation(scenario, until_s=until_s, sample_interval_s=math.inf, recorder=NullRecorder())
    s = sim.run().summary
    if s["status"] == "interrupted":
        # A Ctrl-C inside this truth's run (in-process: a pool's workers ignore SIGINT) stops the
        # batch, not just this run, which would otherwise count as a truth cut short.
        raise KeyboardInterrupt
    design = s["truth"]["design"] if s["truth"] is not None else s["design"]  # the plant's own
    outlet = design["outlet_mass_flow_kg_s"]
    later = s["cycle_peak_psi"][STEADY_FROM_CYCLE - 1 :]
    ratio = s["mean_throughput_kg_s"] / outlet if outlet > 0.0 else None
    return TruthRow(
        index=index,
        parameters=parameters,
        status=s["status"],
        duration_s=s["duration_s"],
        cycles=s["cycles"],
        max_psi=s["max_psi"],
        max_psi_from_cycle_3=max(later) if later else None,
        within_psi_max=s["max_psi"] <= s["psi_max"] + PSI_TOL,
        time_above_psi_max_vibrating_s=s["time_above_psi_max_vibrating_s"],
        mean_throughput_kg_s=s["mean_throughput_kg_s"],
        true_outlet_mass_flow_kg_s=outlet,
        throughput_ratio=ratio,
        true_t_op_s=design["t_op_s"],
        true_t_idle_s=design["t_idle_s"],
    )


def truth_cost(scenario: Scenario, until_s: float | None) -> float:
    """An estimate of a truth's run time, in simulated s: its closed-form discharge time (Eq. 23),
    cut at ``until_s``. A run's events grow with its simulated time (the controller's period is the
    nominal one), so a pool starts the truths of the largest first."""
    design = true_design(scenario)
    if design is None or design.eq23_silo_discharge_time_s is None:
        return math.inf if until_s is None else until_s
    t = design.eq23_silo_discharge_time_s
    return t if until_s is None else min(t, until_s)


def simulate_truths(
    scenario: Scenario,
    n: int,
    *,
    runner: Runner,
    seed: int | None = None,
    until_s: float | None = None,
) -> TruthBatch:
    """Draw ``n`` truths from ``[uncertainty]`` and run the scenario's controller on each (see the module).

    Every truth is checked by the loader before any runs: a draw the rules refuse is a one-line
    :class:`~pulsectl.errors.ScenarioError` naming the truth and its values. On Ctrl-C the batch
    is the truths that finished, ``status`` ``"interrupted"``.
    """
    draws = draw_truths(scenario, n, seed=seed)
    tasks: list[tuple] = []
    costs: list[float] = []
    for i in range(len(draws)):
        # A bad draw is refused here, in one line, before the batch.
        truth = scenario.with_values(truth_values(draws, i), source=f"{scenario.source} truth {i + 1}")
        parameters = {name: float(v) for name, v in zip(draws.names, draws.values[i], strict=True)}
        tasks.append((truth, i + 1, parameters, until_s))
        costs.append(truth_cost(truth, until_s))
    try:
        rows, status = runner.map(run_truth, tasks, desc="truths", costs=costs), "ok"
    except Interrupted as exc:
        rows = [r for r, done in zip(exc.results, exc.done, strict=True) if done]
        status = "interrupted"
    return TruthBatch(scenario=scenario, draws=draws, rows=tuple(rows), until_s=until_s, status=status)


def format_truths(batch: TruthBatch, files: Sequence[Any] = ()) -> str:
    """The table of ``simulate --truths``: one line a truth, then the counts."""
    names = batch.draws.names
    head = " ".join(f"{n[:16]:>16}" for n in names)
    sc, draws = batch.scenario, batch.draws
    lines = [
        f"{sc.name}  ({sc.source}): {len(batch.rows)} truths drawn from [uncertainty] "
        f"(seed {draws.seed}, {draws.distribution}), controller: {sc.control.mode} on the nominal design",
        "",
        f"truth {head}   max Ψ  Ψ cyc≥3  within  throughput  true ṁ_II  ratio",
    ]
    for r in batch.rows:
        values = " ".join(f"{r.parameters[n]:>16.6g}" for n in names)
        later = "-" if r.max_psi_from_cycle_3 is None else f"{r.max_psi_from_cycle_3:.4f}"
        ratio = "-" if r.throughput_ratio is None else f"{r.throughput_ratio:.3f}"
        lines.append(
            f"{r.index:5d} {values}  {r.max_psi:.4f}  {later:>7}  {'yes' if r.within_psi_max else 'NO':>6}"
            f"  {r.mean_throughput_kg_s:8.4f}  {r.true_outlet_mass_flow_kg_s:9.4f}  {ratio:>5}"
        )
    s = batch.summary()
    mp, tr = s["max_psi"], s["throughput_ratio"]
    lines += [
        "",
        f"within Ψ_max     {s['within_psi_max']} of {s['truths']} truths keep max Ψ <= {batch.psi_max:g}",
        f"max Ψ            mean {mp['mean']:.4f}, p95 {mp['p95']:.4f}, max {mp['max']:.4f}",
    ]
    if tr["mean"] is not None:
        lines.append(
            f"throughput/ṁ_II  mean {tr['mean']:.4f}, p5 {tr['p5']:.4f}, min {tr['min']:.4f} "
            "(the true ṁ_II of each truth)"
        )
    for i, path in enumerate(files):
        lines.append(f"{'files' if i == 0 else '':17}{path}")
    return "\n".join(lines) + "\n"
