"""The one-page design report of ``pulsectl report``: one self-contained HTML file to hand on.

Everything is in the one file: the styles inline, the figures as PNG ``data:`` URIs, no script
and no link to the network, so that it opens the same in any browser, offline, mailed or archived.
It holds, in this order: the inputs with their units and sources (the scenario file, a shear
test, a calibration), b_min at rest and vibrated, both bottlenecks, the schedule, the throughput
and the time to empty (closed form and simulated with the drive's ramps), every warning in words,
the validity checks, the one-cycle plot, and where asked the tune heatmap and the calibration's fit.

The numbers are those of ``pulsectl design --json`` and of an in-process ``pulsectl simulate``
of the same file; the report computes nothing of its own.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pulsectl import __version__
from pulsectl.errors import PulsectlError

__all__ = ["SECTIONS", "ReportError", "build_report", "calibration_sources"]

#: The report's sections: (HTML id, heading). A test checks that each renders.
SECTIONS = (
    ("inputs", "Inputs"),
    ("bridging", "Bridging: b_min at rest and vibrated"),
    ("bottlenecks", "The two bottlenecks"),
    ("schedule", "Pulse schedule and throughput"),
    ("checks", "Validity checks"),
    ("warnings", "Warnings"),
    ("cycle", "One cycle"),
)

#: The keys a shear test gives ([powder.shear_test]), and the design's names of their fits.
_SHEAR_KEYS = {
    "powder.internal_friction_angle": "internal_friction_angle_deg",
    "powder.stationary_friction_angle": "stationary_friction_angle_deg",
    "powder.tensile_strength": "tensile_strength_pa",
}
#: A calibrated file's header line: ``# section.key = VALUE UNIT ± SE UNIT (was ...)``.
_CALIBRATED = re.compile(r"^#\s*(?P<key>[a-z_]+\.[a-z_]+)\s*=\s*(?P<value>.+?)\s*±\s*(?P<se>.+?)\s*\(was")


class ReportError(PulsectlError, ValueError):
    """An input of the report that cannot be used (a --tune or --calibration directory without its files)."""


def calibration_sources(text: str) -> dict[str, str]:
    """The keys a ``calibrate``-written scenario says it fitted, each with ``value ± SE`` as written.

    >>> calibration_sources("# powder.permeation_size = 3.1e-05 m ± 2e-07 m (was 3.3e-05 m)\\nname = 'x'")
    {'powder.permeation_size': '3.1e-05 m ± 2e-07 m'}
    """
    found = {}
    for line in text.splitlines():
        m = _CALIBRATED.match(line.strip())
        if m:
            found[m["key"]] = f"{m['value']} ± {m['se']}"
    return found


def _png(draw) -> str:
    buffer = io.BytesIO()
    drawn = draw(buffer)
    if drawn is False:
        return ""
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def _file_png(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]], cls: str = "") -> str:
    h = "".join(f"<th>{_e(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _mm(x: float | None) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x * 1e3:.1f} mm"


def _flow(x: float) -> str:
    return f"{x:.3f} kg/s ({x * 3.6:.2f} t/h)"


def _time(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "—"
    return f"{x:.1f} s" if x < 600.0 else f"{x:.0f} s ({x / 60.0:.1f} min)"


def _inputs(scenario, design: Mapping[str, Any], calibrated: Mapping[str, str]) -> list[list[str]]:
    """(key, value as written, source) for every key the file sets, sections in the file's order."""
    shear = design.get("shear_test") or {}
    rows = []
    for section, table in scenario.raw.items():
        if not isinstance(table, dict):
            continue
        for key, value in table.items():
            if isinstance(value, dict):  # a sub-table such as [powder.shear_test]: summarised below
                continue
            name = f"{section}.{key}"
            written = ", ".join(map(str, value)) if isinstance(value, list) else str(value)
            source = f"calibration: {calibrated[name]}" if name in calibrated else "scenario file"
            rows.append([name, written, source])
    for name, fit in _SHEAR_KEYS.items():
        if fit in shear:
            v = shear[fit]
            unit = "°" if fit.endswith("_deg") else " Pa"
            rows.append(
                [name, f"{v['value']:.4g}{unit}", f"shear test: ± {v['std_error']:.2g}{unit} (std. error)"]
            )
    return rows


def _bottleneck_rows(d: Mapping[str, Any]) -> list[list[str]]:
    gap, out = d["gap"], d["outlet"]
    regime = d.get("flow_regime") or {}

    def both(f):
        return [f(gap, regime.get("gap", {})), f(out, regime.get("outlet", {}))]

    return [
        ["width", *both(lambda b, r: _mm(b["width_m"]))],
        ["b_min vibrated", *both(lambda b, r: _mm(b["b_min_m"]))],
        ["bridges vibrated", *both(lambda b, r: "yes" if b["bridges"] else "no")],
        ["area", *both(lambda b, r: f"{b['area_m2']:.4f} m²")],
        ["v_st", *both(lambda b, r: f"{b['velocity_m_s'] * 1e3:.2f} mm/s")],
        ["t76", *both(lambda b, r: f"{b['t76_s'] * 1e3:.2f} ms")],
        ["mass flow", *both(lambda b, r: _flow(b["mass_flow_kg_s"]))],
        ["Reynolds (Eq. 10)", *both(lambda b, r: f"{r['reynolds']:.3g}" if "reynolds" in r else "—")],
        ["regime", *both(lambda b, r: r.get("regime", "—"))],
    ]


def _checks(d: Mapping[str, Any], idle: str) -> list[list[str]]:
    """(check, verdict, what it means) for what the design's own keys say about its validity."""
    rows = []
    mf = d.get("mass_flow") or {}
    if "cone" in mf:
        ok = mf["cone"] == "mass"
        rows.append(
            [
                "mass flow in the cone (Jenike)",
                "ok" if ok else "WARNING",
                f"{mf['cone']} flow at rest; conical mass-flow limit "
                f"{mf.get('theta_max_cone_deg', float('nan')):.1f}°",
            ]
        )
    regime = d.get("flow_regime") or {}
    for where in ("gap", "outlet"):
        r = regime.get(where)
        if r:
            laminar = r["regime"] == "laminar"
            rows.append(
                [
                    f"air permeation regime, {where}",
                    "ok" if laminar else "note",
                    f"{r['regime']} (Re {r['reynolds']:.3g}; Eq. 9 holds both the laminar and the "
                    "turbulent term)",
                ]
            )
    rest = d.get("bridges_at_rest") or {}
    if rest:
        rows.append(
            [
                "bridging at rest",
                "expected" if rest.get("gap") else "note",
                f"gap {'bridges' if rest.get('gap') else 'flows'}, outlet "
                f"{'bridges' if rest.get('outlet') else 'flows'} without vibration by Eq. 6 (the hopper "
                f"breaks the bridge); the scenario has the outlet {idle.replace('_', ' ')} while idle"
                + (" (the paper's assumption behind Eq. 34)" if idle == "keeps_flowing" else ""),
            ]
        )
    vib = [k for k in ("gap", "outlet") if d[k]["bridges"]]
    rows.append(
        [
            "flow while vibrated",
            "FAILS" if vib else "ok",
            f"{' and '.join(vib)} bridges even vibrated" if vib else "both bottlenecks flow when vibrated",
        ]
    )
    rows.append(
        [
            "the Ψ_max schedule applies",
            "ok" if d.get("schedule_applies") else "WARNING",
            "Eqs. 33-34 give t_op and t_idle"
            if d.get("schedule_applies")
            else "no pulse schedule: see warnings",
        ]
    )
    if mf.get("plane_flow"):
        rows.append(
            [
                "mass flow at the annular gap (plane flow)",
                "NOT CHECKED" if mf["plane_flow"] == "not checked" else str(mf["plane_flow"]),
                "Jenike's plane-flow boundary is a chart and is not computed",
            ]
        )
    if mf.get("phi_e_deg") is not None:
        rows.append(
            [
                "φ_e used for Jenike",
                "note",
                f"{mf['phi_e_deg']:.1f}° ({str(mf.get('phi_e_source', '')).replace('_', ' ')})",
            ]
        )
    jenike = d.get("jenike_b_min_cone_m")
    if jenike is not None:
        rows.append(
            [
                "b_min of the cone, Jenike against Eq. 6",
                "note",
                f"Jenike (H(θ)) {jenike * 1e3:.0f} mm, "
                f"the paper's Eq. 6 {d['b_min_rest']['cone_m'] * 1e3:.0f} mm",
            ]
        )
    floor = d.get("ratio_floor")
    if "ratio_floor" in d:
        rows.append(
            [
                "geometric floor of ṁ_I/ṁ_II",
                "note",
                f"A_gap/A_outlet = {floor:.2f} for any powder, so t_op <= t_idle/(ratio - 1) = "
                f"{d.get('t_op_ceiling_s', float('nan')):.1f} s"
                if floor is not None
                else "none: it needs b_gap >= b_outlet/2 and a flowing gap",
            ]
        )
    ex = d.get("vibration_extrapolation")
    if isinstance(ex, Mapping):
        lo, hi = ex.get("gap_b_min_spread_m", [None, None])
        rows.append(
            [
                "vibration curve (b_min)",
                "WARNING" if ex.get("extrapolated") else "ok",
                f"extrapolated from v_peak {ex['calibrated_from_peak_velocity_m_s']:.3f} m/s: gap b_min "
                f"{_mm(lo)} to {_mm(hi)} over curve shapes"
                if ex.get("extrapolated")
                else "v_peak at the curve's calibration point (f and amplitude act only through v_peak)",
            ]
        )
    return rows


_STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; max-width: 1000px; margin: 1.5em auto; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.1em; } h2 { font-size: 1.15em; border-bottom: 1px solid #ccc; }
.meta { color: #555; } table { border-collapse: collapse; margin: 0.4em 0 1em; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } td.num { text-align: right; } img { max-width: 100%; }
.WARNING, .FAILS { color: #a00; font-weight: bold; } ul.warnings li { margin-bottom: 0.3em; }
.key { font-family: ui-monospace, monospace; } .two { display: flex; gap: 1.2em; align-items: flex-start; }
.two table { font-size: 0.9em; } img.cycle { max-width: 720px; }
"""


def build_report(
    scenario,
    design: Mapping[str, Any],
    result,
    *,
    tune_dir: Path | None = None,
    calibration_dir: Path | None = None,
    scenario_text: str = "",
) -> str:
    """The report's HTML: ``design`` is :func:`pulsectl.commands.design.design_json`, ``result`` a
    :class:`pulsectl.simulation.run.SimulationResult` of the same scenario."""
    from pulsectl.simulation.outputs import draw_cycle_plot

    d, s = design, result.summary
    calibrated = calibration_sources(scenario_text)
    parts = [
        f"<h1>{_e(d['scenario'])}</h1>",
        f'<p class="meta">Design report of <span class="key">{_e(d["source"])}</span>, '
        f"pulsectl {_e(__version__)}; "
        "model after Tomas &amp; Kache (2012). Closed form: Eqs. 6-34; simulated: the event-driven plant "
        "with the drive's ramps.</p>",
    ]

    def section(ident: str, body: str) -> None:
        title = dict(SECTIONS).get(ident, ident)
        parts.append(f'<section id="{ident}"><h2>{_e(title)}</h2>{body}</section>')

    inputs = _inputs(scenario, d, calibrated)
    half = (len(inputs) + 1) // 2
    section(
        "inputs",
        '<div class="two">'
        + _table(("key", "value", "source"), inputs[:half])
        + _table(("key", "value", "source"), inputs[half:])
        + "</div>",
    )
    rest = d.get("b_min_rest") or {}
    section(
        "bridging",
        _table(
            ("", "annular gap (wedge, m=0)", "outlet (cone, m=1)"),
            [
                ["b_min at rest (Eq. 6)", _mm(rest.get("wedge_m")), _mm(rest.get("cone_m"))],
                ["b_min vibrated", _mm(d["gap"]["b_min_m"]), _mm(d["outlet"]["b_min_m"])],
                ["width", _mm(d["gap"]["width_m"]), _mm(d["outlet"]["width_m"])],
            ],
        )
        + f"<p>Vibration: {d['drive']['frequency_hz']:g} Hz × {d['drive']['amplitude_m'] * 1e3:g} mm, "
        f"peak velocity {d['peak_velocity_m_s']:.3f} m/s (b_min depends on frequency and amplitude only "
        "through it).</p>",
    )
    section(
        "bottlenecks",
        _table(("", "gap (I)", "outlet (II)"), _bottleneck_rows(d))
        + f"<p>Limiting: <b>{_e(d['limiting'])}</b>. Volume below the gap "
        f"{d['hopper_volume_m3']:.4f} m³.</p>",
    )
    sim_rows = [
        ["t_op (Eq. 33)", _time(d.get("t_op_s")), _time(s.get("t_op_s"))],
        ["t_idle (Eq. 34)", _time(d.get("t_idle_s")), _time(s.get("t_idle_s"))],
        ["duty cycle", f"{d['duty_cycle']:.3f}" if d.get("duty_cycle") is not None else "—", "—"],
        [
            "mean throughput",
            f"{d['mean_throughput_kg_s']:.3f} kg/s ({d['mean_throughput_kg_s'] * 3.6:.2f} t/h)",
            f"{s['mean_throughput_kg_s']:.3f} kg/s ({s['mean_throughput_kg_s'] * 3.6:.2f} t/h)",
        ],
        ["time to empty the silo", _time(d.get("silo_discharge_time_s")), _time(s.get("silo_empty_time_s"))],
        ["max Ψ", f"Ψ_max {d['psi_max']:g}", f"{s['max_psi']:.3f}"],
        ["cycles", "—", str(s.get("cycles"))],
    ]
    section(
        "schedule",
        _table(("", "closed form", "simulated (drive ramps)"), sim_rows)
        + f"<p>Simulated run: {_e(s['status'])} ({_e(s.get('message', ''))}), mode {_e(s['mode'])}, "
        f"ramps {s.get('ramp_up_s', 0):g} s up / {s.get('ramp_down_s', 0):g} s down.</p>",
    )
    checks = _checks(d, str(d.get("outlet_when_idle", "keeps_flowing")))
    body = "<table><thead><tr><th>check</th><th>verdict</th><th>meaning</th></tr></thead><tbody>"
    body += "".join(
        f'<tr><td>{_e(c)}</td><td class="{_e(v)}">{_e(v)}</td><td>{_e(m)}</td></tr>' for c, v, m in checks
    )
    section("checks", body + "</tbody></table>")
    warnings = list(dict.fromkeys([*(d.get("warnings") or []), *(s.get("warnings") or [])]))
    section(
        "warnings",
        '<ul class="warnings">' + "".join(f"<li>{_e(w)}</li>" for w in warnings) + "</ul>"
        if warnings
        else "<p>None.</p>",
    )
    trace = {k: np.asarray(v) for k, v in result.trace.items()}
    cycle = _png(lambda f: draw_cycle_plot(f, trace, s))
    section(
        "cycle",
        f'<img class="cycle" alt="one steady cycle: Ψ, drive frequency, flows" src="{cycle}">'
        if cycle
        else "<p>No complete pulse cycle in this run (continuous vibration or a single pulse).</p>",
    )
    if tune_dir is not None:
        heat, result_json = tune_dir / "tune_heatmap.png", tune_dir / "tune.json"
        if not heat.is_file():
            raise ReportError(f"--tune {tune_dir}: no tune_heatmap.png (written by `pulsectl tune --out`)")
        text = ""
        if result_json.is_file():
            rec = (json.loads(result_json.read_text()) or {}).get("recommended") or {}
            if rec.get("t_op_s") is not None:
                text = (
                    f"<p>Recommended: t_op {rec['t_op_s']:.1f} s, t_idle {rec['t_idle_s']:.1f} s"
                    + (f", {rec['throughput_mean_kg_s']:.3f} kg/s" if "throughput_mean_kg_s" in rec else "")
                    + ".</p>"
                )
        parts.append(
            f'<section id="tune"><h2>Tuning</h2>{text}'
            f'<img alt="tune heatmap" src="{_file_png(heat)}"></section>'
        )
    if calibration_dir is not None:
        plot = calibration_dir / "calibration.png"
        if not plot.is_file():
            raise ReportError(
                f"--calibration {calibration_dir}: no calibration.png there "
                "(write it with `pulsectl calibrate --out`)"
            )
        parts.append(
            '<section id="calibration"><h2>Calibration</h2>'
            f'<img alt="calibration fit" src="{_file_png(plot)}"></section>'
        )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(d['scenario'])}: design report</title><style>{_STYLE}</style></head><body>"
        + "\n".join(parts)
        + "</body></html>\n"
    )
