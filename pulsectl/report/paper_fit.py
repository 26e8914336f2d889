"""§6 and §7 of the validation report: the paper's text data fitted on rig A, and one reading, conditionally.

§6 runs :func:`pulsectl.analysis.calibration.calibrate`, the code of ``pulsectl calibrate``, on
what the paper's text gives for rig A (``<scenarios>/data/paper/rig_a_cycle_times.csv``, the
measured pulse-time ranges; ``rig_a_bridging.csv``, the bridging threshold), writes the
calibrated scenario beside the report and predicts rig B's files with it. On these data the
ratio t_op/t_idle = 1/(ṁ_I/ṁ_II − 1) is fixed by geometry and the vibrated b_min, and d_eff and
the volume below the gap enter only together: the report shows the free fit's correlation and
fits d_eff with the volume held at the frustum.

§7 is the only place that uses ``rig_a_fig6_gap_velocity.csv``, a hypothetical reading of
Fig. 6 (the text gives no point of it): *if* the points were 20-25 mm/s, two identities of the
mass balance (Eqs. 27, 32-34) that hold for any Eq. 14 say what would follow:

- continuous running with the volume below the gap full (region II): the realised gap velocity
  v measures ṁ_II = ρ_b·A_gap·v, so t_idle = Ψ_max·ρ_b·V/ṁ_II = Ψ_max·V/(A_gap·v);
- pulsed running, v measured while the drive runs (ṁ_I = ρ_b·A_gap·v): Eqs. 33-34 give
  1/t_op + 1/t_idle = ṁ_I/(Ψ_max·ρ_b·V), so V = A_gap·v/(Ψ_max·(1/t_op + 1/t_idle)).

Neither has ρ_b, d_eff or ε in it; :func:`identity_check` checks the first on the model.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

from plant_model import annular_gap_area
from plant_model.hopper import frustum_volume
from pulsectl.analysis import calibration as cal
from pulsectl.files import atomic_write
from pulsectl.report.paper import (
    PAPER_BRIDGING_M2,
    PAPER_FIG6_READING_M_S,
    PAPER_T_IDLE_MEASURED_S,
    PAPER_T_IDLE_S,
    PAPER_T_OP_MEASURED_S,
)
from pulsectl.scenario.adapters import design_scenario
from pulsectl.scenario.load import load_scenario
from pulsectl.scenario.settings import Scenario

__all__ = [
    "FIT_KEYS",
    "PaperFit",
    "admissible_sizes",
    "data_files",
    "fit_paper_data",
    "frustum_bounds",
    "identity_check",
    "section_paper_calibration",
]

#: Below ``--scenarios``: the paper's data files.
PAPER_DATA_DIR = Path("data") / "paper"
#: The report's choices: the scenario each rig's rows start from, the files of the text's data.
RIG_FILES = {"A": "rig_a_gap160.toml", "B": "rig_b_gap160_outlet273.toml"}
TEXT_FILES = ("cycle_times", "bridging")
#: The hypothetical reading of Fig. 6 (its header says so), used only in §7.
READING_FILE = "fig6_gap_velocity"
#: Rig B's Fig. 6 file holds only the plotted axis (0-30 mm/s): a bound the text gives.
AXIS_FILE = "fig6_gap_velocity"
#: The keys fitted on the text's data with the volume held at the frustum (§6, the written scenario).
FIT_KEYS = ("powder.permeation_size", "vibration.k_inf")
#: The volume freed as well: on the text's data it cannot be told from d_eff (§6); with the reading, §7.
FREE_KEYS = ("powder.permeation_size", "hopper.volume_below_gap", "vibration.k_inf")
#: The keys that describe the powder and the vibration, carried from rig A to rig B.
TRANSFERRED = FIT_KEYS
#: The grid of the identity check: d_eff in m and ε; rig A's flowing gaps, m.
IDENTITY_SIZES_M = (10e-6, 33e-6, 70e-6, 150e-6, 400e-6)
IDENTITY_POROSITIES = (0.5, 0.722, 0.85)
IDENTITY_GAPS_M = (0.090, 0.160, 0.170)
#: d_eff values of the table of §6, m.
SIZE_TABLE_M = (29e-6, 29.5e-6, 30e-6, 30.5e-6, 33e-6)
#: Where the report writes the calibrated scenario and its figure, below ``--out``.
CALIBRATED_FILE = Path("calibration") / "rig_a_paper.toml"
FIGURE_FILE = Path("figures") / "calibration_rig_a_paper.png"


def data_file(folder: Path, rig: str, name: str) -> Path:
    """One of the paper's data files of a rig below the scenarios ``folder``."""
    return folder / PAPER_DATA_DIR / f"rig_{rig.lower()}_{name}.csv"


def data_files(folder: Path, rig: str) -> list[Path]:
    """The files of the text's data of one rig (§6's fit): the pulse-time ranges and the threshold."""
    return [data_file(folder, rig, name) for name in TEXT_FILES]


@dataclass(frozen=True)
class Prediction:
    """Rig B's data against the model with rig A's fitted keys: per file, per row."""

    label: str
    scenario: Scenario
    rows: dict[str, dict[str, np.ndarray]]  # data file stem -> column -> model values
    threshold_m2: float  # A_gap at the gap's b_min, the bridging threshold of Fig. 6


@dataclass(frozen=True)
class PaperFit:
    """The text-data fits on rig A, the conditional fit with the reading, and rig B predicted."""

    rig_a: Scenario
    result: cal.CalibrationResult  # text data, volume held at the frustum: the written scenario
    free_result: cal.CalibrationResult  # text data, volume free: d_eff and V not separable
    conditional_result: cal.CalibrationResult  # text data and the reading of Fig. 6, volume free
    data_a: list[cal.DataSet]
    reading: cal.DataSet
    data_b: list[cal.DataSet]
    prediction: Prediction
    threshold_a_m2: float


def _threshold(scenario: Scenario) -> float:
    """A_gap (Eq. 30) at the gap's vibrated b_min of the scenario's drive: Fig. 6's bridging threshold."""
    b_min = float(
        cal.row_model(scenario, {"gap_width_m": np.array([scenario.hopper.gap_width_m])})["gap_b_min_m"][0]
    )
    return float(annular_gap_area(scenario.hopper.diameter_m, b_min))


def fit_paper_data(folder: str | Path) -> PaperFit:
    """The fits of §6 and §7 on rig A's files, and rig B predicted with :data:`TRANSFERRED`."""
    folder = Path(folder)
    rig_a = load_scenario(folder / RIG_FILES["A"])
    rig_b = load_scenario(folder / RIG_FILES["B"])
    data_a = [cal.read_data(p, rig_a) for p in data_files(folder, "A")]
    reading = cal.read_data(data_file(folder, "A", READING_FILE), rig_a)
    data_b = [cal.read_data(data_file(folder, "B", n), rig_b) for n in (AXIS_FILE, *TEXT_FILES)]
    keys = cal.parse_fit([",".join(FIT_KEYS)])
    free = cal.parse_fit([",".join(FREE_KEYS)])
    result = cal.calibrate(rig_a, data_a, keys)
    free_result = cal.calibrate(rig_a, data_a, free)
    conditional = cal.calibrate(rig_a, [reading, *data_a], free)
    own = cal.with_values(rig_b, keys, list(result.values), source=f"{rig_b.source} with rig A's fit")
    prediction = Prediction(
        "rig B's frustum", own, {Path(ds.path).stem: cal.model_of(own, ds) for ds in data_b}, _threshold(own)
    )
    return PaperFit(
        rig_a,
        result,
        free_result,
        conditional,
        data_a,
        reading,
        data_b,
        prediction,
        _threshold(result.scenario),
    )


def _with_size(scenario: Scenario, size_m: float) -> Scenario:
    key = cal.parse_fit(["powder.permeation_size"])
    return cal.with_values(scenario, key, [size_m], source=f"d_eff {size_m * 1e6:g} um")


def admissible_sizes(scenario: Scenario) -> tuple[float, float]:
    """The d_eff interval (m) in which t_op and t_idle of Eqs. 33-34 both lie in the measured ranges.

    Both times fall as d_eff grows (the velocities rise with it); t_idle = 80 s sets the lower end,
    t_op = 20 s the upper (where t_op = 30 s or t_idle = 40 s comes first, that end instead).
    """

    def time(size: float, which: str) -> float:
        d = design_scenario(_with_size(scenario, size))
        return float(d.eqs_33_34_t_op_s if which == "op" else d.eqs_33_34_t_idle_s)

    lo_s, hi_s = 5e-6, 500e-6
    op_lo, op_hi = PAPER_T_OP_MEASURED_S
    idle_lo, idle_hi = PAPER_T_IDLE_MEASURED_S
    lower = max(
        brentq(lambda d: time(d, "idle") - idle_hi, lo_s, hi_s, xtol=1e-12),
        brentq(lambda d: time(d, "op") - op_hi, lo_s, hi_s, xtol=1e-12),
    )
    upper = min(
        brentq(lambda d: time(d, "idle") - idle_lo, lo_s, hi_s, xtol=1e-12),
        brentq(lambda d: time(d, "op") - op_lo, lo_s, hi_s, xtol=1e-12),
    )
    return lower, upper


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
    """The two identities at the ends of the reading's and the measured ranges, on rig A (module)."""
    a = fit.rig_a
    vel = fit.reading
    cyc = next(ds for ds in fit.data_a if ds.kind == "cycle_times")
    v, sv = vel.columns["gap_velocity_m_s"], vel.columns["gap_velocity_m_s_sigma"]
    area = annular_gap_area(a.hopper.diameter_m, vel.columns["gap_width_m"])
    low_av, high_av = float(area.min() * (v - sv).min()), float(area.max() * (v + sv).max())
    psi, rho = a.control.psi_max, a.powder.bulk_density_kg_m3
    t_op_low = float((cyc.columns["t_op_s"] - cyc.columns["t_op_s_sigma"])[0])
    t_idle_low = float((cyc.columns["t_idle_s"] - cyc.columns["t_idle_s_sigma"])[0])
    frustum = a.hopper.hopper_volume_m3
    rate_high = 1 / t_op_low + 1 / t_idle_low  # the shortest times: the largest 1/t_op + 1/t_idle
    return {
        "gap_m": float(vel.columns["gap_width_m"][0]),
        "area_m2": float(area[0]),
        "m_ii_low_kg_s": rho * low_av,
        "m_ii_high_kg_s": rho * high_av,
        "t_idle_high_s": psi * frustum / low_av,
        "t_idle_low_s": psi * frustum / high_av,
        "v_needed_idle_low_m3": t_idle_low * low_av / psi,  # region II, at the shortest measured idle
        "v_needed_pulsed_low_m3": low_av / (psi * rate_high),
        "frustum_m3": frustum,
        "cone_m3": float(frustum_volume(a.hopper.diameter_m, 0.0, a.hopper.half_angle_rad)),
        "t_op_low_s": t_op_low,
        "t_idle_low_s_measured": t_idle_low,
    }


# ----------------------------------------------------------------------- the sections


def _si(x: float, unit: str) -> str:
    if unit == "m" and x < 1e-3:
        return f"{x * 1e6:.1f} µm"
    if unit == "m^3":
        return f"{x:.4f} m³"
    return f"{x:.4f}" if not unit else f"{x:.4g} {unit}"


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A markdown table (the report's tables, §1-§7, all go through this one)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _file(ds: cal.DataSet) -> str:
    return f"`{Path(ds.path).name}`"


def _params(r: cal.CalibrationResult) -> list[list[str]]:
    rows = []
    for i, k in enumerate(r.keys):
        se = None if r.std_errors is None else float(r.std_errors[i])
        shown = (
            f"{_si(r.values[i], k.unit)} ± {_si(se, k.unit)}"
            if se is not None and np.isfinite(se)
            else f"{_si(r.values[i], k.unit)} (no standard error)"
        )
        rows.append(
            [
                f"`{k.key}`",
                _si(r.initial[i], k.unit),
                shown,
                f"{r.values[i] / r.initial[i]:.2f}×",
            ]
        )
    return rows


def _residual_rows(result: cal.CalibrationResult, data: list[cal.DataSet]) -> list[list[str]]:
    names = {ds.path: _file(ds) for ds in data}
    rows = []
    for r in result.residuals:
        unit = {"gap_velocity_m_s": "mm/s", "bridged": "mm"}.get(r["column"], "s")
        scale = 1e3 if unit in ("mm/s", "mm") else 1.0
        rows.append([names[r["file"]], r["column"], r["n"], f"{r['rms'] * scale:.2f} {unit}"])
    return rows


def _prediction_rows(fit: PaperFit) -> list[list[str]]:
    """Rig B's measured columns against the prediction, with (model − measured)/σ."""
    rows = []
    p = fit.prediction
    for ds in fit.data_b:
        stem = Path(ds.path).stem
        if ds.kind == "bridging":
            continue
        for m in ds.measured:
            sigma = ds.sigma(m)
            scale, unit = (1e3, "mm/s") if m == "gap_velocity_m_s" else (1.0, "s")
            for i in range(ds.n):
                x = float(p.rows[stem][m][i])
                rows.append(
                    [
                        f"{ds.columns['gap_width_m'][i] * 1e3:.0f} mm",
                        m,
                        f"{ds.columns[m][i] * scale:.1f} ± {sigma[i] * scale:.1f} {unit}",
                        f"{x * scale:.1f} {unit} ({(x - ds.columns[m][i]) / sigma[i]:+.1f} σ)",
                    ]
                )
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


def _max_correlation(r: cal.CalibrationResult, a: int, b: int) -> float:
    return float("nan") if r.correlation is None else float(r.correlation[a][b])


def _command(files: Sequence[cal.DataSet], keys: Sequence[str]) -> str:
    return (
        f"    pulsectl calibrate scenarios/{RIG_FILES['A']} "
        + " ".join(f"--data scenarios/data/paper/{Path(ds.path).name}" for ds in files)
        + f" --fit {','.join(keys)}\n\n"
    )


def section_paper_calibration(folder: str | Path, out: Path) -> str:
    """§6 and §7 as markdown; writes ``out/calibration/rig_a_paper.toml`` and ``out/figures/...png``."""
    folder = Path(folder)
    fit = fit_paper_data(folder)
    r = fit.result
    for made in (CALIBRATED_FILE, FIGURE_FILE):
        (out / made).parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / CALIBRATED_FILE) as f:
        # Named as in the repository, not by this machine's path to it.
        source = f"scenarios/{RIG_FILES['A']}"
        f.write(cal.calibrated_toml(r, [ds.path for ds in fit.data_a], dated=False, source=source))
    cal.plot_calibration(out / FIGURE_FILE, r)
    return _section_6(fit, folder) + "\n" + _section_7(fit)


def _section_6(fit: PaperFit, folder: Path) -> str:
    r, free = fit.result, fit.free_result
    fitted = dict(zip(FIT_KEYS, r.values, strict=True))
    se = dict(zip(FIT_KEYS, r.std_errors, strict=True))
    d_fit = design_scenario(r.scenario)
    lower, upper = admissible_sizes(fit.rig_a)
    rows = []
    for size in SIZE_TABLE_M:
        d = design_scenario(_with_size(fit.rig_a, size))
        inside = (
            PAPER_T_OP_MEASURED_S[0] <= d.eqs_33_34_t_op_s <= PAPER_T_OP_MEASURED_S[1]
            and PAPER_T_IDLE_MEASURED_S[0] <= d.eqs_33_34_t_idle_s <= PAPER_T_IDLE_MEASURED_S[1]
        )
        rows.append(
            [
                f"{size * 1e6:g} µm",
                f"{d.eqs_33_34_t_op_s:.1f} s",
                f"{d.eqs_33_34_t_idle_s:.1f} s",
                "both inside" if inside else "outside",
            ]
        )
    d_lo = design_scenario(_with_size(fit.rig_a, lower))
    d_hi = design_scenario(_with_size(fit.rig_a, upper))
    corr = _max_correlation(free, 0, 1)
    cyc_b = next(x for x in fit.data_b if x.kind == "cycle_times")
    stem = Path(cyc_b.path).stem
    own = fit.prediction
    own_t = {m: float(own.rows[stem][m][0]) for m in cyc_b.measured}
    own_z = {m: _z(own_t[m], cyc_b, m) for m in cyc_b.measured}
    ref_b = load_scenario(folder / RIG_FILES["B"])
    ref_idle_b = float(cal.model_of(ref_b, cyc_b)["t_idle_s"][0])
    axis_b = next(x for x in fit.data_b if x.kind == "steady_flows")
    v_b, s_b = axis_b.columns["gap_velocity_m_s"], axis_b.sigma("gap_velocity_m_s")
    bridging_b = next(x for x in fit.data_b if x.kind == "bridging")
    files = ", ".join(_file(ds) for ds in fit.data_a)
    t_op, t_idle = d_fit.eqs_33_34_t_op_s, d_fit.eqs_33_34_t_idle_s
    return (
        "## 6. Calibrated on the text's data of rig A, predicted for rig B\n\n"
        "The paper's data as files (`scenarios/data/paper/`, each header says how its numbers were read). "
        f"What the text gives for rig A is {files}: the measured pulse times, operation 20-30 s and idle "
        "40-80 s (the sentence names no rig and no gap; the 160 mm gap is our assignment), and the "
        "bridging threshold, A_gap < 0.08 m². The paper's own model values, 30 s and 60 s, are not "
        "measurements and are not fitted. `python -m pulsectl.report` runs `pulsectl calibrate` on these "
        f"files from `scenarios/{RIG_FILES['A']}`.\n\n"
        "**d_eff and the volume are not separable on these data.** Freeing "
        f"{', '.join(f'`{k}`' for k in FREE_KEYS)}:\n\n"
        + _command(fit.data_a, FREE_KEYS)
        + (
            f"gives a correlation of {corr:+.3f} between d_eff and the volume (identifiable: "
            if np.isfinite(corr)
            else "names them one combination, V with ṁ_II from cycle times alone, and holds d_eff "
            "(identifiable: "
        )
        + f"{'yes' if free.identifiable else 'no'}). The reason is in Eqs. 33-34: t_op/t_idle = "
        "1/(ṁ_I/ṁ_II − 1) is fixed by the geometry and the vibrated b_min (in the laminar regime v_gap and "
        "v_outlet both grow as d_eff², so their ratio does not move), and the times themselves scale as "
        "V/d_eff². The pulse times can fix V/d_eff², not d_eff and V apart.\n\n"
        f"**With the volume held at the frustum** ({fit.rig_a.hopper.hopper_volume_m3:.4f} m³, §6.1 of "
        f"model.md), fitting {', '.join(f'`{k}`' for k in FIT_KEYS)}:\n\n"
        + _command(fit.data_a, FIT_KEYS)
        + _table(["key", "initial", "fitted ± std error", "moved"], _params(r))
        + f"\n\n{r.evaluations} model evaluations; identifiable: {'yes' if r.identifiable else 'no'}. "
        "Residuals (fitted − measured, rms):\n\n"
        f"{_table(['file', 'column', 'rows', 'rms'], _residual_rows(r, fit.data_a))}\n\n"
        f"![rig A's text data against the fit](figures/{FIGURE_FILE.name})\n\n"
        f"The calibrated scenario, [{CALIBRATED_FILE.as_posix()}]({CALIBRATED_FILE.as_posix()}), has d_eff "
        f"{_si(fitted[FIT_KEYS[0]], 'm')} ± {_si(se[FIT_KEYS[0]], 'm')} and gives t_op {t_op:.1f} s, "
        f"t_idle {t_idle:.1f} s: both inside the measured ranges. k_inf goes to {fitted[FIT_KEYS[1]]:.4f} ± "
        f"{se[FIT_KEYS[1]]:.4f} on rig A's threshold (A_gap {fit.threshold_a_m2:.3f} m² against the paper's "
        f"{PAPER_BRIDGING_M2['A']:g} m²). On the frustum, every d_eff from {lower * 1e6:.1f} to "
        f"{upper * 1e6:.1f} µm puts both times inside their ranges (t_op {d_hi.eqs_33_34_t_op_s:.1f}-"
        f"{d_lo.eqs_33_34_t_op_s:.1f} s, t_idle {d_hi.eqs_33_34_t_idle_s:.1f}-"
        f"{d_lo.eqs_33_34_t_idle_s:.1f} s):\n\n"
        + _table(["d_eff", "t_op (Eq. 33)", "t_idle (Eq. 34)", "against 20-30 s, 40-80 s"], rows)
        + "\n\n"
        f"The shipped reference limestone's d_eff of 33 µm was set to give the paper's *model* idle time of "
        f"{PAPER_T_IDLE_S:g} s; the 160 mm gap's t_op then comes out below 20 s. So §1's t_op does not "
        "disagree with the measurements: it follows only from fitting t_idle to the paper's model value. "
        "On the text's data, rig A's pulse times are reproduced by the frustum and a d_eff in the range "
        "above.\n\n"
        "**Rig B, predicted** (no rig B data fitted) with rig A's d_eff and k_inf on rig B's own frustum "
        f"({own.scenario.hopper.hopper_volume_m3:.3f} m³). Rig B's velocity file holds only Fig. 6's "
        f"plotted axis ({(v_b - s_b).min() * 1e3:g}-{(v_b + s_b).max() * 1e3:g} mm/s), a bound the text "
        "gives; its cycle times are the same sentence, assigned to rig B by us:\n\n"
        + _table(["gap", "column", "rig B's data", f"model, {own.label}"], _prediction_rows(fit))
        + f"\n\nBridging threshold: the model puts it at A_gap {own.threshold_m2:.3f} m² on rig B against "
        f"the paper's {PAPER_BRIDGING_M2['B']:g} m² ({_file(bridging_b)}), "
        f"{own.threshold_m2 / PAPER_BRIDGING_M2['B'] - 1:+.0%}: one vibration curve for both rigs at one "
        "drive setting cannot give rig B the lower threshold the text states (rig B's drive setting is "
        "not in the paper). The velocities sit inside the axis, which tests little. The pulse times: on rig "
        f"B's frustum rig A's d_eff gives t_idle {own_t['t_idle_s']:.0f} s (the reference limestone "
        f"{ref_idle_b:.0f} s) and t_op {own_t['t_op_s']:.1f} s, {own_z['t_idle_s']:+.1f} σ and "
        f"{own_z['t_op_s']:+.1f} σ from the measured ranges: if the sentence describes rig B too, its volume "
        "below the gap is not its frustum, or its outlet passes far more than Eq. 14 gives; the text does "
        "not say which rig the sentence describes.\n"
    )


def _section_7(fit: PaperFit) -> str:
    c = fit.conditional_result
    reading = fit.reading
    cond = dict(zip(FREE_KEYS, c.values, strict=True))
    se = dict(zip(FREE_KEYS, c.std_errors, strict=True))
    bounds = frustum_bounds(fit)
    points, worst = identity_check(fit.rig_a, np.asarray(IDENTITY_GAPS_M))
    cone, frustum = bounds["cone_m3"], bounds["frustum_m3"]
    outlet_mm = fit.rig_a.hopper.outlet_width_m * 1e3
    idle = PAPER_T_IDLE_MEASURED_S
    lo, hi = PAPER_FIG6_READING_M_S
    v_text = float(cal.model_of(fit.result.scenario, reading)["gap_velocity_m_s"][0])
    v_ref = float(cal.model_of(fit.rig_a, reading)["gap_velocity_m_s"][0])
    v_fit = cond["hopper.volume_below_gap"]
    gap_mm = bounds["gap_m"] * 1e3
    return (
        f"## 7. If Fig. 6's points were {lo * 1e3:.0f}-{hi * 1e3:.0f} mm/s, then ...\n\n"
        "The text gives no point of Fig. 6. `rig_a_fig6_gap_velocity.csv` holds a reading of the plotted "
        f"points made for this project, {lo * 1e3:.0f}-{hi * 1e3:.0f} mm/s, as **one datum** (one row, at "
        f"the {gap_mm:.0f} mm gap, A_gap {bounds['area_m2']:.4f} m²): a hypothesis, not the paper's data. "
        "Nothing above rests on it. *If* it held, the following would follow.\n\n"
        f"1. **The model's velocities would be low.** With the text's fit (§6) the realised gap velocity of "
        f"continuous running at {gap_mm:.0f} mm is {v_text * 1e3:.1f} mm/s, with the reference limestone "
        f"{v_ref * 1e3:.1f} mm/s: {lo / v_text:.1f}-{hi / v_text:.1f} times below the reading.\n"
        "2. **The reading and the measured pulse times would contradict the frustum, whatever the "
        "permeation model.** Read as the realised velocity of continuous running (region II, the volume "
        f"below the gap full), v measures ṁ_II = ρ_b·A_gap·v = {bounds['m_ii_low_kg_s']:.2f}-"
        f"{bounds['m_ii_high_kg_s']:.2f} kg/s, and Eq. 34 gives t_idle = Ψ_max·V/(A_gap·v) = "
        f"{bounds['t_idle_low_s']:.1f}-{bounds['t_idle_high_s']:.1f} s on the frustum ({frustum:.4f} m³), "
        f"against the measured {idle[0]:g}-{idle[1]:g} s: neither ρ_b nor d_eff nor ε is in that expression. "
        f"The model obeys it: over d_eff of {', '.join(f'{d * 1e6:g}' for d in IDENTITY_SIZES_M)} µm and ε "
        f"of {', '.join(f'{e:g}' for e in IDENTITY_POROSITIES)} at rig A's flowing gaps, its {points} "
        f"region-II points give t_idle·A_gap·v/(Ψ_max·V) = 1 within {worst:.0e}. A {idle[0]:g} s idle at "
        f"the slow end of the reading needs V = {bounds['v_needed_idle_low_m3']:.3f} m³. Read instead as "
        "the gap's ṁ_I while the drive runs in pulses, Eqs. 33-34 give V = A_gap·v/(Ψ_max·(1/t_op + "
        f"1/t_idle)): at the most favourable ends ({lo * 1e3:.0f} mm/s, t_op {bounds['t_op_low_s']:g} s, "
        f"t_idle {bounds['t_idle_low_s_measured']:g} s) V ≥ {bounds['v_needed_pulsed_low_m3']:.4f} m³, "
        f"{_against(bounds['v_needed_pulsed_low_m3'], frustum, cone, outlet_mm)}.\n"
        "3. **A fit would put the volume far outside the hopper.** Fitting d_eff, the volume and k_inf to "
        "the reading and the text's data together:\n\n"
        + _command([reading, *fit.data_a], FREE_KEYS)
        + f"gives d_eff {_si(cond['powder.permeation_size'], 'm')} ± "
        f"{_si(se['powder.permeation_size'], 'm')} "
        f"and V = {v_fit:.3f}"
        + (
            f" ± {se['hopper.volume_below_gap']:.3f} m³"
            if np.isfinite(se["hopper.volume_below_gap"])
            else " m³ (no standard error: the data bound it from one side only)"
        )
        + f", {v_fit / frustum:.1f} times the "
        f"frustum and {v_fit / cone:.1f} times the whole cone to its apex ({cone:.4f} m³) (identifiable: "
        f"{'yes' if c.identifiable else 'no'}, {c.evaluations} evaluations). With the reading entered once "
        "per flowing gap instead, as three rows of one reading, the fit would count it three times and "
        "move V by its weight, not by new information.\n\n"
        "What could lift these, beyond our model, if the reading held: a bulk density at the gap below "
        "that in the volume (the paper assumes one ρ_b), pulses that overfill past Ψ_max, velocities "
        "measured at another drive setting than the pulse times. The paper itself says that its "
        'calculated and real mass flow rates differ ("the fit between calculated and real mass flow rates '
        'should be improved", section 3.2), without saying by how much.\n'
    )
