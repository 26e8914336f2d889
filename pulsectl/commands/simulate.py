"""``pulsectl simulate SCENARIO [--out DIR]``: run the plant and its pulse controller, write the outputs.

Runs :class:`pulsectl.simulation.run.Simulation` from a full silo to empty (or to
``--until``), prints a summary (a table, or JSON with ``--json``) and, with
``--out``, writes ``trace.csv``, ``events.jsonl``, ``summary.json`` and
``plot.png`` there (:mod:`pulsectl.simulation.outputs`: one run's whole set, swapped in at the end).

Ctrl-C or SIGTERM stops the run between two SimPy events, where the plant's
state is consistent, so within a fraction of a second of wall time whatever the
scenario; the outputs up to that moment are written as a whole set (status
``interrupted``) and the exit status is 130, also when the signal comes while
the files are being finished. A second signal stops at once: ``--out`` then
keeps its earlier set, whole.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from pulsectl.analysis.parallel import SerialRunner, make_runner
from pulsectl.analysis.truths import format_truths, simulate_truths
from pulsectl.canbus.faults import split_faults
from pulsectl.canbus.logs import open_log
from pulsectl.canbus.profiles import DEFAULT_PROFILE, add_profile_arguments, chosen
from pulsectl.canbus.simbus import simulated_bus_pair
from pulsectl.commands import summary
from pulsectl.commands.options import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    interrupted,
    load_checked,
    out_dir_option,
    signals_held,
    time_option,
    with_plant_faults,
)
from pulsectl.errors import OptionError
from pulsectl.files import FileSet, dumps_json, write_csv
from pulsectl.scenario.settings import Scenario
from pulsectl.simulation.outputs import OutputSet, PlotStopped
from pulsectl.simulation.run import STATUSES, Loop, NullRecorder, Simulation, SimulationResult

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help=summary("simulate"),
        description=(
            "Run the discrete-event plant (mass balance, drive, bridging) under the pulse controller "
            "of the scenario's [control], from the full silo until it is empty, print a summary and "
            "with --out write trace.csv, events.jsonl, summary.json and plot.png. "
            f"Statuses: {', '.join(STATUSES)}. Ctrl-C or SIGTERM stops the run, writes what it has "
            "and exits with status 130."
        ),
    )
    p.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/rig_a_gap160.toml")
    p.add_argument("--out", metavar="DIR", help="write the four files into DIR (made if missing)")
    p.add_argument(
        "--until",
        metavar="TIME",
        help='stop at this simulated time, e.g. "2h" or "7200 s" (default [simulation] until, else empty)',
    )
    p.add_argument(
        "--sample-interval",
        metavar="TIME",
        help='trace sampling, e.g. "1 s" (default [simulation] sample_interval); events are always rows',
    )
    can_group = p.add_argument_group("closed loop over CAN, in simulated time")
    can_group.add_argument(
        "--bus",
        choices=("inprocess", "virtual"),
        default="inprocess",
        help="inprocess: the controller drives the plant directly; virtual: the plant and "
        "controller nodes exchange the DBC's frames on an in-process simulated-time bus",
    )
    add_profile_arguments(can_group, "simulate", prefix="with --bus virtual: ")
    can_group.add_argument(
        "--can-log",
        metavar="FILE",
        help="with --bus virtual: record every frame (.blf or .asc) with its simulated time",
    )
    can_group.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="with --bus virtual: inject MESSAGE:KIND[=VALUE][@START[-END]] (see pulsectl.canbus.faults)",
    )
    truths = p.add_argument_group("a batch of truths drawn from [uncertainty]")
    truths.add_argument(
        "--truths",
        type=int,
        metavar="N",
        help="run the scenario's controller (on its nominal design) on N plants drawn from [uncertainty] "
        "and print one line a truth and the counts; --out DIR writes truths.csv and truths.json",
    )
    truths.add_argument(
        "--seed", type=int, metavar="S", help="with --truths: seed of the draws (default [uncertainty] seed)"
    )
    truths.add_argument(
        "--workers", type=int, metavar="N", help="with --truths: worker processes (default: one per core)"
    )
    truths.add_argument(
        "--scheduler", metavar="URL", help="with --truths: an existing Dask scheduler, e.g. tcp://HOST:8786"
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON (SI units)")
    p.add_argument("--no-plot", action="store_true", help="do not write plot.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    until_s = time_option("--until", args.until)
    sample_interval_s = time_option("--sample-interval", args.sample_interval)
    if args.truths is None:
        for flag in ("seed", "workers", "scheduler"):
            if getattr(args, flag) is not None:
                raise OptionError(f"--{flag} needs --truths")
    else:
        return run_truths(args, until_s)
    scenario = load_checked(args.scenario)
    progress = not args.no_progress and sys.stderr.isatty()
    plant_faults, faults = split_faults(args.fault)
    scenario = with_plant_faults(scenario, plant_faults)  # the plant's own: in every loop and profile
    if args.bus == "inprocess" and (args.can_log or faults or args.profile != DEFAULT_PROFILE):
        raise OptionError("--can-log, --fault on a DBC message and --profile need --bus virtual")
    profile, options = chosen(args, "simulate")
    if args.out and args.can_log and _inside(args.can_log, args.out):
        raise OptionError(
            f"--can-log {args.can_log} must not be inside --out {args.out}, which a run replaces"
        )
    stop = StopRequest()
    # One handler from before the run to the end: a stop request is never dropped.
    with _handle_signals({signal.SIGINT: stop.handler, signal.SIGTERM: stop.handler}):
        # A bad --out (a file, unwritable, full) fails here, before the run.
        with OutputSet(args.out) if args.out is not None else contextlib.nullcontext() as out:
            with contextlib.ExitStack() as stack:
                loop = None
                if args.bus == "virtual":
                    buses = stack.enter_context(simulated_bus_pair())
                    logger = open_log(args.can_log)
                    if logger is not None:
                        stack.callback(logger.stop)  # flushed and closed, also on Ctrl-C
                    loop = profile.simulated_loop(buses, on_frame=logger, faults=faults, options=options)
                sim = make_simulation(
                    scenario,
                    until_s=until_s,
                    sample_interval_s=sample_interval_s,
                    loop=loop,
                    # Without --out nothing keeps the rows: no samples taken and thrown away.
                    recorder=out if out is not None else NullRecorder(),
                    stop=stop,
                )
                result = run_with_progress(sim, progress=progress)
            result, files = finish_outputs(sim, result, out, stop, plot=not args.no_plot)
    if args.json:
        sys.stdout.write(dumps_json(result.summary, indent=2) + "\n")
    else:
        sys.stdout.write(format_summary(result.summary, files, message=result.message))
    if result.status == "interrupted" or stop.requested():
        print("pulsectl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    if result.status == "event_budget":
        print(f"pulsectl: error: {scenario.source}: {result.message}", file=sys.stderr)
        return EXIT_ERROR
    return 0


#: The files of ``simulate --truths --out DIR``.
TRUTH_FILES = {"table": "truths.csv", "result": "truths.json"}
#: Fewer truths than this run in this process: a pool's start-up would cost more than it saves.
SMALL_BATCH = 16


def run_truths(args: argparse.Namespace, until_s: float | None) -> int:
    """``simulate --truths N``: the batch of :mod:`pulsectl.analysis.truths`, its table and its files."""
    if args.truths < 1:
        raise OptionError(f"--truths must be >= 1, got {args.truths}")
    if args.seed is not None and args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    for flag, given in (
        ("--bus virtual", args.bus != "inprocess"),
        ("--can-log", args.can_log),
        ("--fault", args.fault),
        ("--sample-interval", args.sample_interval),
    ):
        if given:
            raise OptionError(f"{flag} is for one run; --truths runs each truth in-process, keeping no trace")
    scenario = load_checked(args.scenario)
    out = out_dir_option(args.out)
    small = args.truths < SMALL_BATCH and args.workers is None and not args.scheduler
    files: list[Path] = []
    with contextlib.ExitStack() as stack:
        # Staged beside --out from the start (a bad --out fails now), swapped in whole at the end.
        staged = stack.enter_context(FileSet(out, list(TRUTH_FILES.values()))) if out is not None else None
        with SerialRunner() if small else make_runner(args.workers, args.scheduler) as runner:
            batch = simulate_truths(scenario, args.truths, runner=runner, seed=args.seed, until_s=until_s)
        if staged is not None:
            # Both files of this batch, or the earlier set (a Ctrl-C, a SIGKILL); interrupted, the
            # table of the truths that finished (as sweep keeps its points).
            with signals_held():
                staged.write(
                    TRUTH_FILES["table"], lambda p: write_csv(p, batch.csv_columns(), batch.csv_rows())
                )
                if batch.status == "ok":
                    staged.write_text(TRUTH_FILES["result"], dumps_json(batch.to_dict(), indent=2) + "\n")
                files = staged.commit()
    if batch.status == "interrupted":
        return interrupted((len(batch.rows), len(batch.draws), "truths", files[0]) if files else None)
    if args.json:
        sys.stdout.write(dumps_json(batch.to_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(format_truths(batch, files))
    return 0


def finish_outputs(
    sim: Simulation,
    result: SimulationResult,
    out: OutputSet | None,
    stop: StopRequest,
    *,
    plot: bool = True,
) -> tuple[SimulationResult, dict[str, Path]]:
    """The final result and, with ``out``, its files swapped in whole.

    A stop request that arrives after the simulation ended, while the files are
    being finished, still makes the run ``interrupted`` (summary and exit
    status): the plot is then abandoned, as it was drawn for the other status,
    and the set is committed without it. From the last look at the request to
    the swap, SIGINT and SIGTERM are blocked, so the summary's status and the
    committed set always agree; a signal in that short window is taken after
    the swap (the exit status is still 130).
    """
    if stop.insisted():
        raise KeyboardInterrupt
    if out is not None:
        out.close_streams()
        if plot:
            late = None if result.status == "interrupted" else stop.requested
            with contextlib.suppress(PlotStopped):
                out.write_plot(result.summary, stop=late)
    with signals_held():
        if stop.insisted():
            raise KeyboardInterrupt
        if stop.requested() and result.status != "interrupted":
            result = sim.result("interrupted")
            if out is not None:
                out.drop_plot()
        if out is None:
            return result, {}
        out.write_summary(result.summary)
        return result, out.commit()


def make_simulation(
    scenario: Scenario,
    *,
    until_s: float | None = None,
    sample_interval_s: float | None = None,
    loop: Loop | None = None,
    recorder: Any = None,
    stop: StopRequest | None = None,
) -> Simulation:
    """The :class:`Simulation` of ``simulate``'s options, asking ``stop`` between every two events."""
    return Simulation(
        scenario,
        until_s=until_s,
        sample_interval_s=sample_interval_s,
        loop=loop,
        recorder=recorder,
        stop_requested=stop.requested if stop is not None else None,
    )


def run_with_progress(sim: Simulation, *, progress: bool = False) -> SimulationResult:
    """Run ``sim``, with a progress bar on stderr if ``progress``."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=sim.horizon_s,
            file=sys.stderr,
            desc="simulating",
            bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
            leave=False,
        )

        def on_progress(now_s: float, horizon_s: float) -> None:
            bar.update(now_s - bar.n)

        sim.on_progress = on_progress
    try:
        log.info(
            "simulating %s: until %.0f s, samples every %g s",
            sim.scenario.source,
            sim.horizon_s,
            sim.sample_interval_s,
        )
        return sim.run()
    finally:
        if bar is not None:
            bar.close()


def run_simulation(
    scenario: Scenario,
    *,
    until_s: float | None = None,
    sample_interval_s: float | None = None,
    progress: bool = False,
    loop: Loop | None = None,
) -> SimulationResult:
    """Run ``scenario`` in memory; SIGINT and SIGTERM stop it between two events (status ``interrupted``).

    Stopping between events rather than wherever the signal lands keeps the
    plant's state whole (a KeyboardInterrupt inside a state update could leave
    the mass balance open in the last row). A second signal raises at once.
    """
    stop = StopRequest()
    with _handle_signals({signal.SIGINT: stop.handler, signal.SIGTERM: stop.handler}):
        sim = make_simulation(
            scenario,
            until_s=until_s,
            sample_interval_s=sample_interval_s,
            loop=loop,
            stop=stop,
        )
        result = run_with_progress(sim, progress=progress)
        result, _ = finish_outputs(sim, result, None, stop)
    return result


class StopRequest:
    """The first SIGINT/SIGTERM asks the run to stop (see :meth:`requested`); a second raises at once.

    SimPy turns an exception inside a process into a failed event, so a
    KeyboardInterrupt raised mid-event may never leave the run: the caller
    asks :meth:`insisted` after the run and before the commit instead.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.count = 0

    def handler(self, signum: int, frame: Any) -> None:
        self.count += 1
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def requested(self) -> bool:
        return self.signum is not None

    def insisted(self) -> bool:
        """A second signal came: stop at once and write nothing."""
        return self.count > 1


def _inside(path: str, directory: str) -> bool:
    """Whether ``path`` lies in ``directory`` (both as the OS resolves them)."""
    return Path(os.path.realpath(directory)) in Path(os.path.realpath(path)).parents


@contextlib.contextmanager
def _handle_signals(handlers: Mapping[int, Any]) -> Iterator[None]:
    """Install signal handlers for the block and restore the old ones after.

    Only in the main thread (Python's rule), and not over a signal the parent
    process ignores (``SIG_IGN``, as for a background job).
    """
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum, handler in handlers.items():
            previous = signal.getsignal(signum)
            if previous is signal.SIG_IGN:
                continue
            old[signum] = previous
            signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, previous in old.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)


def format_summary(
    summary: Mapping[str, Any], files: Mapping[str, Path] | None = None, *, message: str | None = None
) -> str:
    """The human summary of ``pulsectl simulate``: the run, its Ψ, its mass balance and the files.

    ``message`` replaces the summary's (the result's adds advice to some statuses).
    """
    s = summary
    design = s.get("design", {})
    duration = float(s["duration_s"])
    rows = [f"{s['scenario']}  ({s['source']})", ""]
    rows.append(f"status           {s['status']}: {message or s['message']}")
    line = f"duration         {_time(duration)}"
    if design.get("silo_discharge_time_s") is not None:
        line += f"; closed form empties in {_time(design['silo_discharge_time_s'])} (Eq. 23)"
    rows.append(line)
    empty = s.get("silo_empty_time_s")
    rows.append(f"silo empty at    {'not empty' if empty is None else _time(empty)}")
    rows.append(f"discharged       {s['discharged_kg']:.1f} of {s['initial_mass_kg']:.1f} kg")
    mean = float(s["mean_throughput_kg_s"])
    line = f"mean throughput  {mean:.3f} kg/s ({mean * 3.6:.2f} t/h)"
    design_mean = design.get("mean_throughput_kg_s")
    if design_mean is not None:
        line += f"; design ṁ {design_mean:.3f} kg/s (closed form)"
        if design_mean > 0.0:
            line += f", {signed(100.0 * (mean / design_mean - 1.0), 1)} %"
    rows.append(line)
    rows += _truth_rows(s)
    line = f"cycles           {s['cycles']} ({s['mode']}"
    if s.get("t_op_s") is not None:
        idle = s.get("t_idle_s")
        line += f": t_op {s['t_op_s']:.1f} s, t_idle {'inf' if idle is None else f'{idle:.1f} s'}"
    rows.append(line + ")")
    rows += _adaptive_rows(s.get("adaptive"))
    over = "ABOVE" if s["max_psi"] > s["psi_max"] + 1e-9 else "within"
    digits = 4 if over == "ABOVE" else 3
    rows.append(f"max Ψ            {s['max_psi']:.{digits}f} ({over} Ψ_max {s['psi_max']:g})")
    rows.append(f"peak Ψ per cycle {_peaks(s.get('cycle_peak_psi') or [], s['psi_max'], s['mode'])}")

    def share(x: float) -> str:
        return f", {100.0 * x / duration:.0f} % of the run" if duration > 0.0 and x > 0.0 else ""

    above = float(s["time_above_psi_max_vibrating_s"])
    full = float(s["time_full_vibrating_s"])
    bridged = float(s["gap_bridged_time_s"])
    rows.append(f"time above Ψ_max {above:.1f} s while vibrating{share(above)}")
    rows.append(f"time full        {full:.1f} s while vibrating{share(full)}")
    rows.append(f"gap bridged      {bridged:.0f} s{share(bridged)} (drive off or too slow to open it)")
    if s.get("schedule_applies") is False:
        rows.append("EQS. 33-34 DO NOT APPLY: their schedule cannot be relied on to hold Ψ_max; why below")
    rows += [f"warning          {w}" for w in s.get("warnings") or []]
    error = float(s["mass_balance_error_kg"])
    initial = float(s["initial_mass_kg"])
    relative = f" ({abs(error) / initial:.1e} relative)" if initial > 0.0 else ""
    rows.append(f"mass balance     error {error:.2e} kg{relative}")
    can_stats = s.get("can")
    if can_stats:
        for side in ("plant", "controller"):
            st = can_stats[side]
            bad = {k: v for k, v in st["rejected"].items() if v}
            rows.append(
                f"CAN {side:10}   sent {sum(st['sent'].values())}, accepted {sum(st['accepted'].values())}, "
                f"rejected {sum(bad.values())}{' ' + str(bad) if bad else ''}"
            )
        for fault in can_stats.get("drive_faults", []):
            rows.append(
                f"drive fault      code {fault['code']} at {fault['t_s']:.3f} s (safe state, latched)"
            )
    if files:
        for i, (_kind, path) in enumerate(files.items()):
            rows.append(f"{'files' if i == 0 else '':17}{path}")
    return "\n".join(rows) + "\n"


def _truth_rows(s: Mapping[str, Any]) -> list[str]:
    """The summary's lines on ``[truth]``: what it overrides, both designs, the run against the truth's ideal.

    >>> flows = {"outlet_mass_flow_kg_s": 0.446, "mean_throughput_kg_s": 0.446}
    >>> design = {"t_op_s": 19.6, "t_idle_s": 59.8, **flows}
    >>> true = {"t_op_s": 26.5, "t_idle_s": 80.6, **flows}
    >>> s = {"design": design, "mean_throughput_kg_s": 0.43, "max_psi": 0.6, "psi_max": 0.8,
    ...      "truth": {"design": true, "overrides": {"hopper.volume_below_gap": "0.06 m^3"},
    ...                "throughput_ratio": 0.43 / 0.446, "max_psi_margin": 0.2}}
    >>> print("\\n".join(_truth_rows(s)))
    truth            hopper.volume_below_gap = "0.06 m^3" (the plant's; design and controller nominal)
    design nominal   t_op 19.6 s, t_idle 59.8 s, ṁ_II 0.446 kg/s, throughput 0.446 kg/s
    design of truth  t_op 26.5 s, t_idle 80.6 s, ṁ_II 0.446 kg/s, throughput 0.446 kg/s
    against truth    throughput 96.4 % of the true ṁ_II; max Ψ 0.600, margin +0.200 to Ψ_max 0.8
    """
    truth = s.get("truth")
    if not truth:
        return []
    given = ", ".join(f"{k} = {dumps_json(v)}" for k, v in truth["overrides"].items())
    rows = [f"truth            {given} (the plant's; design and controller nominal)"]
    for label, d in (("design nominal  ", s["design"]), ("design of truth ", truth["design"])):
        rows.append(
            f"{label} t_op {_maybe_s(d['t_op_s'])}, t_idle {_maybe_s(d['t_idle_s'])}, "
            f"ṁ_II {d['outlet_mass_flow_kg_s']:.3f} kg/s, throughput {_maybe_kg_s(d['mean_throughput_kg_s'])}"
        )
    ratio = truth["throughput_ratio"]
    share = "no true ṁ_II" if ratio is None else f"{100.0 * ratio:.1f} % of the true ṁ_II"
    rows.append(
        f"against truth    throughput {share}; max Ψ {s['max_psi']:.3f}, "
        f"margin {signed(truth['max_psi_margin'], 3)} to Ψ_max {s['psi_max']:g}"
    )
    return rows


def signed(value: float, digits: int) -> str:
    """``value`` with its sign and ``digits`` decimals; what rounds to zero is "+0.0", never "-0.0"."""
    return f"{round(value, digits) + 0.0:+.{digits}f}"


def _maybe_s(seconds: float | None) -> str:
    return "none" if seconds is None else f"{seconds:.1f} s"


def _maybe_kg_s(flow: float | None) -> str:
    return "none" if flow is None else f"{flow:.3f} kg/s"


def _time(seconds: float) -> str:
    if seconds >= 7200.0:
        return f"{seconds:.0f} s ({seconds / 3600.0:.2f} h)"
    if seconds >= 120.0:
        return f"{seconds:.0f} s ({seconds / 60.0:.1f} min)"
    return f"{seconds:.1f} s"


def _adaptive_rows(a: dict | None) -> list[str]:
    """What the adaptive controller learnt and detected (adaptive mode only)."""
    if not a:
        return []
    cycles = a.get("cycles") or []
    last = cycles[-1] if cycles else {}
    rows = [
        f"adaptive         learnt ṁ_II {a['outlet_flow_kg_s']:.3f} kg/s, gap flow "
        f"x{a['gap_flow_factor']:.3f} of the model, volume {a['volume_capacity_kg']:.1f} kg "
        f"(switch at Ψ {a['switch_psi']:g})"
    ]
    if "t_op_s" in last:
        rows.append(
            f"                 last cycle t_op {last['t_op_s']:.1f} s, t_idle {last['t_idle_s']:.1f} s, "
            f"aimed at peak Ψ {last.get('predicted_peak_psi', float('nan')):.3f}"
        )
    rows.append(f"alarm            {a['alarm']}" + (f": {a['reason']}" if a["alarm"] != "none" else ""))
    return rows


def _peaks(peaks: Sequence[float], psi_max: float = 1.0, mode: str = "schedule") -> str:
    """First three and the last peak; whether the complete cycles' peaks are steady or rise.

    The last cycle is cut short by the end of the run, so it takes no part in the judgement. Peaks
    that rise past ``psi_max`` are the timer's knife edge ("creeps up past Ψ_max"); peaks that rise
    and stay below it are only "rising" (in adaptive mode, the margin shrinking as the controller
    learns: working as designed, not an alarm).

    >>> _peaks([0.8, 0.8, 0.8, 0.8, 0.05], 0.8)
    '0.800 0.800 0.800 ... 0.050 (last); steady: complete cycles 0.800-0.800'
    >>> _peaks([0.70, 0.72, 0.75, 0.79, 0.83, 0.5], 0.8)
    '0.700 0.720 0.750 ... 0.500 (last); creeps up past Ψ_max 0.8: 0.700 -> 0.830 over 5 complete cycles'
    >>> _peaks([0.46, 0.66, 0.70, 0.74, 0.75, 0.3], 0.8, "adaptive")
    '0.460 0.660 0.700 ... 0.300 (last); rising as the controller learns: 0.460 -> 0.750 over 5 complete \
cycles, below Ψ_max 0.8'
    """
    if not peaks:
        return "none"
    shown = " ".join(f"{p:.3f}" for p in peaks[:3])
    if len(peaks) > 3:
        shown += f" ... {peaks[-1]:.3f} (last)"
    complete = list(peaks[:-1])
    if len(complete) < 2:
        return shown
    head, tail = max(complete[:3]), max(complete[-3:])
    if tail - head > 1e-3:
        n, top = len(complete), max(complete)
        rise = f"{complete[0]:.3f} -> {top:.3f} over {n} complete cycles"
        if top > psi_max + 1e-9:
            return f"{shown}; creeps up past Ψ_max {psi_max:g}: {rise}"
        why = "as the controller learns" if mode == "adaptive" else "toward Ψ_max"
        return f"{shown}; rising {why}: {rise}, below Ψ_max {psi_max:g}"
    return f"{shown}; steady: complete cycles {min(complete):.3f}-{max(complete):.3f}"


__all__ = [
    "StopRequest",
    "add_parser",
    "finish_outputs",
    "format_summary",
    "make_simulation",
    "run",
    "run_simulation",
    "run_with_progress",
    "time_option",
]
