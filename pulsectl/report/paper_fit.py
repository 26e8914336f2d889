"""§6 of the validation report: calibrate on rig A's paper data, predict rig B, and test the frustum.

``python -m pulsectl.report`` runs :func:`pulsectl.analysis.calibration.calibrate`, the code of
``pulsectl calibrate``, on the paper's rig A files (``<scenarios>/data/paper/rig_a_*.csv``:
Fig. 6 velocities, the measured pulse times, the bridging threshold), writes the calibrated
scenario beside the report, and predicts rig B's files with the fitted powder and vibration keys.
It also checks the reading of issue 11 that Fig. 6's velocities and the measured pulse times
together contradict the frustum volume below the gap whatever the permeation model, from two
identities of the mass balance (Eqs. 27, 32-34) that hold for any Eq. 14:

- continuous running with the volume below the gap full (region II): the realised gap velocity
  v measures ṁ_II = ρ_b·A_gap·v, so t_idle = Ψ_max·ρ_b·V/ṁ_II = Ψ_max·V/(A_gap·v);
  where the gap limits (region I) ṁ_II is larger still, so t_idle ≤ Ψ_max·V/(A_gap·v);
- pulsed running, v measured while the drive runs (ṁ_I = ρ_b·A_gap·v): Eqs. 33-34 give
  1/t_op + 1/t_idle = ṁ_I/(Ψ_max·ρ_b·V), so V = A_gap·v/(Ψ_max·(1/t_op + 1/t_idle)).

Neither has ρ_b, d_eff or ε in it. The report checks the first on the model over a grid of
d_eff and ε (:func:`identity_check`) and evaluates both at the ends of the paper's ranges.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_model import annular_gap_area
from plant_model.hopper import frustum_volume
from pulsectl.analysis import calibration as cal
from pulsectl.files import atomic_write
from pulsectl.report.paper import PAPER_BRIDGING_M2, PAPER_T_IDLE_MEASURED_S
from pulsectl.scenario.load import load_scenario
from pulsectl.scenario.settings import Scenario

__all__ = [
    "FIT_KEYS",
    "PaperFit",
    "fit_paper_data",
    "frustum_bounds",
    "identity_check",
    "section_paper_calibration",
]

#: Below ``--scenarios``: the paper's data files.
PAPER_DATA_DIR = Path("data") / "paper"
#: The report's choices: the scenario each rig's rows start from, the keys fitted on rig A.
RIG_FILES = {"A": "rig_a_gap160.toml", "B": "rig_b_gap160_outlet273.toml"}
DATA_FILES = ("fig6_gap_velocity", "cycle_times", "bridging")
FIT_KEYS = ("powder.permeation_size", "hopper.volume_below_gap", "vibration.k_inf")
#: The keys that describe the powder and the vibration, carried from rig A to rig B.
TRANSFERRED = ("powder.permeation_size", "vibration.k_inf")
#: The grid of the identity check: d_eff in m and ε.
IDENTITY_SIZES_M = (10e-6, 33e-6, 70e-6, 150e-6, 400e-6)
IDENTITY_POROSITIES = (0.5, 0.722, 0.85)
#: Where the report writes the calibrated scenario and its figure, below ``--out``.
CALIBRATED_FILE = Path("calibration") / "rig_a_paper.toml"
FIGURE_FILE = Path("figures") / "calibration_rig_a_paper.png"


def data_files(folder: Path, rig: str) -> list[Path]:
    """The paper's data files of one rig below the scenarios ``folder``."""
    return [folder / PAPER_DATA_DIR / f"rig_{rig.lower()}_{name}.csv" for name in DATA_FILES]


@dataclass(frozen=True)
class Prediction:
    """Rig B's data against the model with rig A's fitted keys: per file, per row."""

    label: str
    scenario: Scenario
    rows: dict[str, dict[str, np.ndarray]]  # data file stem -> column -> model values
    threshold_m2: float  # A_gap at the gap's b_min, the bridging threshold of Fig. 6


@dataclass(frozen=True)
class PaperFit:
    """The fit on rig A, the fit with the frustum held, and the predictions for rig B."""

    rig_a: Scenario
    result: cal.CalibrationResult
    frustum_result: cal.CalibrationResult  # volume_below_gap held at the frustum
    data_a: list[cal.DataSet]
    data_b: list[cal.DataSet]
    predictions: list[Prediction]
    threshold_a_m2: float


def _threshold(scenario: Scenario) -> float:
    """A_gap (Eq. 30) at the gap's vibrated b_min of the scenario's drive: Fig. 6's bridging threshold."""
    b_min = float(
        cal.row_model(scenario, {"gap_width_m": np.array([scenario.hopper.gap_width_m])})["gap_b_min_m"][0]
    )
    return float(annular_gap_area(scenario.hopper.diameter_m, b_min))


def fit_paper_data(folder: str | Path) -> PaperFit:
    """Fit :data:`FIT_KEYS` on rig A's paper data; predict rig B's with :data:`TRANSFERRED` (see module)."""
    folder = Path(folder)
    rig_a = load_scenario(folder / RIG_FILES["A"])
    rig_b = load_scenario(folder / RIG_FILES["B"])
    data_a = [cal.read_data(p, rig_a) for p in data_files(folder, "A")]
    data_b = [cal.read_data(p, rig_b) for p in data_files(folder, "B")]
    keys = cal.parse_fit([",".join(FIT_KEYS)])
    result = cal.calibrate(rig_a, data_a, keys)
    held = cal.parse_fit([",".join(k for k in FIT_KEYS if k != "hopper.volume_below_gap")])
    frustum_result = cal.calibrate(rig_a, data_a, held)
    fitted = dict(zip(FIT_KEYS, result.values, strict=True))
    moved = [k for k in keys if k.key in TRANSFERRED]
    b_values = [fitted[k.key] for k in moved]
    own = cal.with_values(rig_b, moved, b_values, source=f"{rig_b.source} with rig A's fit")
    # The volume below the gap as the same share of the cone as the fit found on rig A.
    scale = fitted["hopper.volume_below_gap"] / rig_a.hopper.hopper_volume_m3
    volume = next(k for k in keys if k.key == "hopper.volume_below_gap")
    scaled = cal.with_values(
        own, [volume], [scale * own.hopper.hopper_volume_m3], source=f"{own.source}, V scaled"
    )
    predictions = [
        Prediction(
            label,
            s,
            {Path(ds.path).stem: cal.model_of(s, ds) for ds in data_b},
            _threshold(s),
        )
        for label, s in (("rig B's frustum", own), ("V scaled as on rig A", scaled))
    ]
    return PaperFit(rig_a, result, frustum_result, data_a, data_b, predictions, _threshold(result.scenario))


def identity_check(scenario: Scenario, widths_m: np.ndarray) -> tuple[int, float]:
    """t_idle·A_gap·v/(Ψ_max·V) of the model at ``widths_m`` over a grid of d_eff and ε, in region II.

    Returns the number of region-II points and the largest |t_idle·A_gap·v/(Ψ_max·V) − 1| among them.

    Region II: the realised gap velocity is the outlet's ṁ_II/(ρ_b·A_gap); the identity
    t_idle = Ψ_max·V/(A_gap·v) then holds whatever Eq. 14 gives.
    """
    keys = cal.parse_fit(["powder.permeation_size,powder.porosity"])
    widths = np.asarray(widths_m, dtype=float)
    count, worst = 0, 0.0
    for d, eps in itertools.product(IDENTITY_SIZES_M, IDENTITY_POROSITIES):
        s = cal.with_values(scenario, keys, [d, eps], source="identity grid")
        f = cal.row_model(s, {"gap_width_m": widths})
        region_ii = f["gap_mass_flow_kg_s"] > f["outlet_mass_flow_kg_s"]
        area = annular_gap_area(s.hopper.diameter_m, widths)
        ratio = f["t_idle_s"] * area * f["gap_velocity_m_s"] / (s.control.psi_max * s.hopper.hopper_volume_m3)
        count += int(region_ii.sum())
        if region_ii.any():
            worst = max(worst, float(np.max(np.abs(ratio[region_ii] - 1.0))))
    return count, worst


def frustum_bounds(fit: PaperFit) -> dict[str, float]:
    """The two identities at the ends of the paper's ranges, on rig A's geometry (see the module)."""
    a = fit.rig_a
    vel = next(ds for ds in fit.data_a if ds.kind == "steady_flows")
    cyc = next(ds for ds in fit.data_a if ds.kind == "cycle_times")
    v, sv = vel.columns["gap_velocity_m_s"], vel.columns["gap_velocity_m_s_sigma"]
    area = annular_gap_area(a.hopper.diameter_m, vel.columns["gap_width_m"])
    low_av, high_av = float(area.min() * (v - sv).min()), float(area.max() * (v + sv).max())
    psi, rho = a.control.psi_max, a.powder.bulk_density_kg_m3
    t_op = (
        (cyc.columns["t_op_s"] - cyc.columns["t_op_s_sigma"])[0],
        (cyc.columns["t_op_s"] + cyc.columns["t_op_s_sigma"])[0],
    )
    t_idle = (
        (cyc.columns["t_idle_s"] - cyc.columns["t_idle_s_sigma"])[0],
        (cyc.columns["t_idle_s"] + cyc.columns["t_idle_s_sigma"])[0],
    )
    frustum = a.hopper.hopper_volume_m3
    rate_high = 1 / t_op[0] + 1 / t_idle[0]  # the shortest times: the largest 1/t_op + 1/t_idle
    ref = float(annular_gap_area(a.hopper.diameter_m, a.hopper.gap_width_m))
    return {
        "av_low_m3_s": low_av,
        "av_high_m3_s": high_av,
        "m_ii_low_kg_s": rho * low_av,
        "m_ii_high_kg_s": rho * high_av,
        "t_idle_high_s": psi * frustum / low_av,
        "t_idle_low_s": psi * frustum / high_av,
        "v_needed_idle_low_m3": t_idle[0] * low_av / psi,  # region II, at the shortest measured idle
        "v_needed_pulsed_low_m3": low_av / (psi * rate_high),
        "v_needed_pulsed_ref_m3": ref * float((v - sv).min()) / (psi * rate_high),
        "ref_gap_m": a.hopper.gap_width_m,
        "frustum_m3": frustum,
        "cone_m3": float(frustum_volume(a.hopper.diameter_m, 0.0, a.hopper.half_angle_rad)),
        "t_op_low_s": t_op[0],
        "t_idle_low_s_measured": t_idle[0],
    }


# ----------------------------------------------------------------------- the section


def _si(x: float, unit: str) -> str:
    if unit == "m" and x < 1e-3:
        return f"{x * 1e6:.1f} µm"
    if unit == "m^3":
        return f"{x:.4f} m³"
    return f"{x:.4f}" if not unit else f"{x:.4g} {unit}"


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A markdown table (the report's tables, §1-§6, all go through this one)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _file(ds: cal.DataSet) -> str:
    return f"`{Path(ds.path).name}`"


def _residual_rows(result: cal.CalibrationResult, data: list[cal.DataSet]) -> list[list[str]]:
    names = {ds.path: _file(ds) for ds in data}
    rows = []
    for r in result.residuals:
        unit = {"gap_velocity_m_s": "mm/s", "bridged": "mm"}.get(r["column"], "s")
        scale = 1e3 if unit in ("mm/s", "mm") else 1.0
        rows.append([names[r["file"]], r["column"], r["n"], f"{r['rms'] * scale:.2f} {unit}"])
    return rows


def _prediction_rows(fit: PaperFit) -> list[list[str]]:
    """Rig B's measured columns against each prediction, with (model − measured)/σ."""
    rows = []
    for ds in fit.data_b:
        stem = Path(ds.path).stem
        if ds.kind == "bridging":
            continue
        for m in ds.measured:
            sigma = ds.sigma(m)
            for i in range(ds.n):
                cells = [f"{ds.columns['gap_width_m'][i] * 1e3:.0f} mm", m]
                scale, unit = (1e3, "mm/s") if m == "gap_velocity_m_s" else (1.0, "s")
                cells.append(f"{ds.columns[m][i] * scale:.1f} ± {sigma[i] * scale:.1f} {unit}")
                for p in fit.predictions:
                    x = float(p.rows[stem][m][i])
                    cells.append(f"{x * scale:.1f} {unit} ({(x - ds.columns[m][i]) / sigma[i]:+.1f} σ)")
                rows.append(cells)
    return rows


def _against(volume: float, frustum: float, cone: float, outlet_mm: float) -> str:
    """Where a needed volume stands against the frustum and the whole cone, in words."""
    if volume > cone:
        return f"above the frustum ({frustum:.4f} m³) and the whole cone ({cone:.4f} m³)"
    if volume > frustum:
        return (
            f"{volume / frustum - 1:.0%} above the frustum ({frustum:.4f} m³) and below the whole cone to "
            f"its apex ({cone:.4f} m³), more than the cone holds above its {outlet_mm:.0f} mm outlet"
        )
    return f"within the frustum ({frustum:.4f} m³)"


def _z(value: float, ds: cal.DataSet, column: str) -> float:
    """(model − measured)/σ of the first row of ``column``."""
    return (value - float(ds.columns[column][0])) / float(ds.sigma(column)[0])


def section_paper_calibration(folder: str | Path, out: Path) -> str:
    """§6 as markdown; writes ``out/calibration/rig_a_paper.toml`` and ``out/figures/...png``."""
    folder = Path(folder)
    fit = fit_paper_data(folder)
    r, held = fit.result, fit.frustum_result
    for made in (CALIBRATED_FILE, FIGURE_FILE):
        (out / made).parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / CALIBRATED_FILE) as f:
        # Named as in the repository, not by this machine's path to it.
        source = f"scenarios/{RIG_FILES['A']}"
        f.write(cal.calibrated_toml(r, [ds.path for ds in fit.data_a], dated=False, source=source))
    cal.plot_calibration(out / FIGURE_FILE, r)
    bounds = frustum_bounds(fit)
    velocities = next(ds for ds in fit.data_a if ds.kind == "steady_flows")
    points, worst = identity_check(fit.rig_a, velocities.columns["gap_width_m"])
    fitted = dict(zip(FIT_KEYS, r.values, strict=True))
    se = dict(zip(FIT_KEYS, r.std_errors, strict=True))
    params = [
        [
            f"`{k.key}`",
            _si(r.initial[i], k.unit),
            f"{_si(r.values[i], k.unit)} ± {_si(r.std_errors[i], k.unit)}"
            if np.isfinite(r.std_errors[i])
            else f"{_si(r.values[i], k.unit)} (no standard error)",
            f"{r.values[i] / r.initial[i]:.2f}×",
        ]
        for i, k in enumerate(r.keys)
    ]
    held_d = dict(zip([k.key for k in held.keys], held.values, strict=True))
    held_res = {x["column"]: x["rms"] for x in held.residuals}
    own, scaled = fit.predictions
    cone, frustum = bounds["cone_m3"], bounds["frustum_m3"]
    outlet_mm = fit.rig_a.hopper.outlet_width_m * 1e3
    idle = PAPER_T_IDLE_MEASURED_S
    vel_b = next(x for x in fit.data_b if x.kind == "steady_flows")
    v_b, s_b = vel_b.columns["gap_velocity_m_s"], vel_b.sigma("gap_velocity_m_s")
    vel_b_low, vel_b_high = float((v_b - s_b).min()), float((v_b + s_b).max())
    files = ", ".join(_file(ds) for ds in fit.data_a)
    p = len(FIT_KEYS)
    corr = max(
        (abs(c) for i in range(p) for j in range(p) if i != j and np.isfinite(c := r.correlation[i][j])),
        default=float("nan"),
    )
    v_fit = fitted["hopper.volume_below_gap"]
    vel_model = cal.model_of(r.scenario, fit.data_a[0])["gap_velocity_m_s"]
    widths = ", ".join(f"{b * 1e3:.0f}" for b in fit.data_a[0].columns["gap_width_m"])
    bridging_b = next(x for x in fit.data_b if x.kind == "bridging")
    cyc_b = next(x for x in fit.data_b if x.kind == "cycle_times")
    stem = Path(cyc_b.path).stem
    own_t = {m: float(own.rows[stem][m][0]) for m in cyc_b.measured}
    own_z = {m: _z(own_t[m], cyc_b, m) for m in cyc_b.measured}
    scaled_z = {m: _z(float(scaled.rows[stem][m][0]), cyc_b, m) for m in cyc_b.measured}
    ref_idle_b = float(cal.model_of(load_scenario(folder / RIG_FILES["B"]), cyc_b)["t_idle_s"][0])
    cone_words = "no volume that fits below rig A's gap" if v_fit > cone else "a volume that fits in the cone"
    command = (
        f"    pulsectl calibrate scenarios/{RIG_FILES['A']} "
        + " ".join(f"--data scenarios/data/paper/{Path(ds.path).name}" for ds in fit.data_a)
        + f" --fit {','.join(FIT_KEYS)}\n\n"
    )
    return (
        "## 6. Calibrated on rig A's data, predicted for rig B\n\n"
        "The paper's data as files (`scenarios/data/paper/`, each header says how its numbers were read "
        "off the paper): Fig. 6's measured gap velocities, the measured pulse times of the full-scale "
        "tests and the bridging thresholds, for each rig. `python -m pulsectl.report` runs `pulsectl "
        f"calibrate` on rig A's files ({files}) from `scenarios/{RIG_FILES['A']}`, fitting "
        f"{', '.join(f'`{k}`' for k in FIT_KEYS)}; it writes the calibrated scenario to "
        f"[{CALIBRATED_FILE.as_posix()}]({CALIBRATED_FILE.as_posix()}) and the fit's figure below. The "
        "same command:\n\n"
        + command
        + f"{_table(['key', 'initial', 'fitted ± std error', 'moved'], params)}\n\n"
        f"{r.evaluations} model evaluations; identifiable: {'yes' if r.identifiable else 'no'} "
        f"(largest correlation {corr:.2f}). Residuals (fitted − measured, rms):\n\n"
        f"{_table(['file', 'column', 'rows', 'rms'], _residual_rows(r, fit.data_a))}\n\n"
        f"![rig A's paper data against the fit](figures/{FIGURE_FILE.name})\n\n"
        f"**Which parameters moved.** d_eff from {_si(r.initial[0], 'm')} to {_si(fitted[FIT_KEYS[0]], 'm')} "
        "(the gap and outlet velocities grow with it, about as d_eff² while the permeation stays laminar), "
        f"and the volume below the gap from the frustum's {r.initial[1]:.4f} m³ to {v_fit:.3f}"
        + (
            f" ± {se[FIT_KEYS[1]]:.3f} m³"
            if np.isfinite(se[FIT_KEYS[1]])
            else " m³ (a limit: no standard error)"
        )
        + f", {v_fit / r.initial[1]:.1f} times the frustum and "
        f"{v_fit / cone:.1f} times the whole cone of the {fit.rig_a.hopper.diameter_m * 1e3:.0f} mm "
        f"vibrating hopper down to its apex ({cone:.4f} m³): {cone_words}. k_inf goes from "
        f"{r.initial[2]:g} to "
        f"{fitted[FIT_KEYS[2]]:.4f} ± {se[FIT_KEYS[2]]:.4f}, fitted to rig A's bridging threshold (A_gap "
        f"{fit.threshold_a_m2:.3f} m² against the paper's {PAPER_BRIDGING_M2['A']:g} m²).\n\n"
        "**What still does not fit.** With the volume free the pulse times come within their ranges, but "
        "the velocities do not take Fig. 6's shape as read: in region II the model's realised velocity "
        f"falls as 1/A_gap ({', '.join(f'{x * 1e3:.1f}' for x in vel_model)} mm/s at {widths} mm) where "
        "the reading has one value for all three gaps. With the volume held at the frustum (fitting d_eff "
        f"and k_inf only) the best compromise is d_eff {_si(held_d[FIT_KEYS[0]], 'm')}, with the velocities "
        f"off by {held_res['gap_velocity_m_s'] * 1e3:.1f} mm/s rms and t_op, t_idle off by "
        f"{held_res['t_op_s']:.1f} s and {held_res['t_idle_s']:.1f} s: no permeation size reproduces the "
        "velocities and the pulse times on the frustum.\n\n"
        "**Rig B, predicted** (no rig B data fitted) with rig A's d_eff and k_inf, on rig B's own frustum "
        f"({own.scenario.hopper.hopper_volume_m3:.3f} m³), and with the volume scaled as on rig A "
        f"({scaled.scenario.hopper.hopper_volume_m3:.2f} m³, the same {v_fit / r.initial[1]:.1f}× the "
        "frustum):\n\n"
        + _table(
            ["gap", "column", "rig B's data (read)", f"model, {own.label}", f"model, {scaled.label}"],
            _prediction_rows(fit),
        )
        + f"\n\nBridging threshold: the model puts it at A_gap {own.threshold_m2:.3f} m² on rig B against "
        f"the paper's {PAPER_BRIDGING_M2['B']:g} m² ({_file(bridging_b)}), "
        f"{own.threshold_m2 / PAPER_BRIDGING_M2['B'] - 1:+.0%}: one vibration curve for both rigs at one "
        "drive setting cannot give rig B the lower threshold Fig. 6 shows (rig B's drive setting is not in "
        "the paper). The rig B velocities sit inside the only bounds their reading gives "
        f"({vel_b_low * 1e3:g}-{vel_b_high * 1e3:g} mm/s), "
        "which tests little. The pulse times: on rig B's own frustum rig A's d_eff brings t_idle to "
        f"{own_t['t_idle_s']:.0f} s (the reference limestone gives {ref_idle_b:.0f} s) and t_op to "
        f"{own_t['t_op_s']:.1f} s, {own_z['t_idle_s']:+.1f} σ and {own_z['t_op_s']:+.1f} σ from the measured "
        f"ranges; with the volume scaled as on rig A both lie far above them ({scaled_z['t_idle_s']:+.1f} σ, "
        f"{scaled_z['t_op_s']:+.1f} σ). Rig B's pulse times do not follow from rig A's fit under either "
        "volume; what the volume below rig B's gap is, only a measurement there can tell.\n\n"
        "**The frustum contradiction, checked.** Issue 11 reads the numbers as: with the frustum volume, "
        "20-25 mm/s at A_gap = 0.14-0.23 m² would give ṁ_II = 2.2-4.3 kg/s and t_idle 6-12 s whatever the "
        "permeation model. It holds, and the reason is the mass balance alone. Read as Fig. 6's realised "
        "velocity of continuous running (region II, the volume below the gap full), v measures ṁ_II = "
        f"ρ_b·A_gap·v = {bounds['m_ii_low_kg_s']:.2f}-{bounds['m_ii_high_kg_s']:.2f} kg/s, and Eq. 34 gives "
        f"t_idle = Ψ_max·V/(A_gap·v) = {bounds['t_idle_low_s']:.1f}-{bounds['t_idle_high_s']:.1f} s on the "
        f"frustum ({frustum:.4f} m³), against the measured {idle[0]:g}-{idle[1]:g} s: neither ρ_b nor "
        "d_eff nor ε is in that expression (where the gap limits, region I, ṁ_II is larger and t_idle "
        "shorter still). The model "
        f"obeys it: over d_eff of {', '.join(f'{d * 1e6:g}' for d in IDENTITY_SIZES_M)} µm and ε of "
        f"{', '.join(f'{e:g}' for e in IDENTITY_POROSITIES)} at rig A's flowing gaps, its {points} region-II "
        f"points give t_idle·A_gap·v/(Ψ_max·V) = 1 within {worst:.0e}. A {idle[0]:g} s idle at the slowest "
        f"reading needs V = {bounds['v_needed_idle_low_m3']:.3f} m³. Read instead as the gap's ṁ_I "
        "while the drive runs in pulses, Eqs. 33-34 give V = A_gap·v/(Ψ_max·(1/t_op + 1/t_idle)), "
        "again free of the permeation "
        f"model: at the most favourable ends (20 mm/s, t_op {bounds['t_op_low_s']:g} s, t_idle "
        f"{bounds['t_idle_low_s_measured']:g} s) V ≥ {bounds['v_needed_pulsed_low_m3']:.4f} m³ at the 90 mm "
        f"gap, {_against(bounds['v_needed_pulsed_low_m3'], frustum, cone, outlet_mm)}, and "
        f"{bounds['v_needed_pulsed_ref_m3']:.4f} m³ at {bounds['ref_gap_m'] * 1e3:.0f} mm, "
        f"{_against(bounds['v_needed_pulsed_ref_m3'], frustum, cone, outlet_mm)}. So the paper's "
        "velocities and pulse times together contradict the frustum volume, not d_eff; in the second "
        "reading only just at the smallest gap and the ends of every range, clearly at the others. "
        "What could lift it, beyond our model: a bulk density at the gap below that in the volume (the "
        "paper assumes one ρ_b), pulses that overfill past Ψ_max, or velocities measured at another "
        "drive setting than the pulse times.\n"
    )
