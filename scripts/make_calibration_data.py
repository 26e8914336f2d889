"""Write the synthetic rig A measurements of scenarios/data/ that scenarios/README.md calibrates on.

The data are simulated by pulsectl itself from hidden values that differ from the shipped
scenario (scenarios/rig_a_gap160.toml): d_eff = 45 µm instead of 33 µm and a volume below the gap
of 0.030 m³ instead of the frustum's 0.0444 m³. Sensor noise is Gaussian with the σ stated in
each file's header; the seed is fixed, so the files are reproducible::

    python scripts/make_calibration_data.py [--out scenarios/data]

Files: ``rig_a_steady_flows.csv`` (realised gap velocity and outlet mass flow at ten gap widths,
continuous running), ``rig_a_cycle_times.csv`` (t_op and t_idle at four gap widths) and
``rig_a_load_cells.csv`` (a full discharge of the silo, the load cells every 2 s).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import sys
from pathlib import Path

import numpy as np

if importlib.util.find_spec("pulsectl") is None:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pulsectl.analysis import calibration as cal
from pulsectl.commands.options import DefaultsHelpFormatter
from pulsectl.scenario.load import load_scenario
from pulsectl.simulation.run import Simulation

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = {"powder.permeation_size": 45e-6, "hopper.volume_below_gap": 0.030}
SEED = 2012


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "scenarios" / "data"), help="directory of the CSV files")
    return p


def write(path: Path, header: list[str], columns: dict[str, np.ndarray], fmt: dict[str, str]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        for line in header:
            f.write(f"# {line}\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow(list(columns))
        for row in zip(*columns.values(), strict=True):
            w.writerow([format(x, fmt.get(name, ".6g")) for name, x in zip(columns, row, strict=True)])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml")
    keys = cal.parse_fit([",".join(HIDDEN)])
    truth = cal.with_values(scenario, keys, list(HIDDEN.values()), source="hidden")
    rng = np.random.default_rng(SEED)
    made_by = "synthetic: made by scripts/make_calibration_data.py from rig_a_gap160.toml with "
    made_by += "permeation_size = 45 um and volume_below_gap = 0.030 m^3 (hidden values)"

    gaps = np.linspace(0.06, 0.25, 10)
    base = {"gap_width_m": gaps, "frequency_hz": np.full(10, 25.0), "amplitude_m": np.full(10, 1e-3)}
    flows = cal.row_model(truth, base)
    steady = {
        **base,
        "gap_velocity_m_s": flows["gap_velocity_m_s"] * (1 + 0.03 * rng.standard_normal(10)),
        "outlet_mass_flow_kg_s": flows["outlet_mass_flow_kg_s"] * (1 + 0.03 * rng.standard_normal(10)),
    }
    write(
        out / "rig_a_steady_flows.csv", [made_by, "noise: 3 % relative on both measured columns"], steady, {}
    )

    cycle_gaps = np.array([0.14, 0.16, 0.2, 0.25])
    cyc = cal.row_model(truth, {"gap_width_m": cycle_gaps})
    cycles = {
        "gap_width_m": cycle_gaps,
        "t_op_s": cyc["t_op_s"] + rng.normal(0.0, 1.0, 4),
        "t_idle_s": cyc["t_idle_s"] + rng.normal(0.0, 2.0, 4),
    }
    write(
        out / "rig_a_cycle_times.csv",
        [made_by, "noise: 1 s on t_op, 2 s on t_idle; at psi_max 0.8"],
        cycles,
        {},
    )

    horizon = Simulation(truth).run().trace["t_s"][-1]
    t = np.arange(0.0, horizon, 2.0)
    run = Simulation(truth, until_s=float(t[-1]), sample_interval_s=2.0).run().trace
    keep = np.r_[run["t_s"][1:] > run["t_s"][:-1], True]
    ts = run["t_s"][keep]
    load = run["silo_mass_kg"][keep] + run["hopper_mass_kg"][keep]
    # No drive_on column: the scenario's own controller is assumed (Eqs. 33-34 at psi_max), as it
    # ran here; a drive_on sampled every 2 s would shift the replayed edges by up to 2 s.
    trace = {"t_s": t, "load_cell_mass_kg": np.interp(t, ts, load) + rng.normal(0.0, 0.5, t.size)}
    write(
        out / "rig_a_load_cells.csv",
        [made_by, "noise: 0.5 kg on the load cells (silo plus the volume below the gap)"],
        trace,
        {"t_s": ".1f", "load_cell_mass_kg": ".2f"},
    )
    print(f"wrote {out}/rig_a_steady_flows.csv, rig_a_cycle_times.csv, rig_a_load_cells.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
