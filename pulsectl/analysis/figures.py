"""Figures and tables of ``pulsectl tune``, ``pulsectl sweep`` and the validation report.

PNG and CSV files are written whole or not at all (:mod:`pulsectl.files`).
Matplotlib's object-oriented API on the Agg canvas: no pyplot, no global backend.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from pulsectl.files import new_figure, save_png

__all__ = [
    "plot_fig6",
    "plot_pulsed_vs_continuous",
    "plot_sweep",
    "plot_tune_heatmap",
]

#: Fig. 6 region colours: bridging, region I (gap-limited), region II (outlet-limited).
REGION_COLOURS = {"bridging": "0.85", "I": "#cfe3f5", "II": "#fbe0c3"}


def _edges(x: np.ndarray) -> np.ndarray:
    mid = 0.5 * (x[1:] + x[:-1])
    return np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])


def plot_tune_heatmap(path, result) -> None:
    """Max Ψ and mean throughput over the (t_op, t_idle) grid of a tuning result.

    ``result`` is a :class:`~pulsectl.analysis.tuning.TuneResult`.

    The feasible region is bounded by the contour at psi_max (with
    ``[uncertainty]``: of the share quantile of max Ψ over the samples); the
    infeasible cells are hatched, and left out of the throughput map. The
    recommended schedule is a star, the Eqs. 33-34 schedule a red circle.
    """
    g = result.grid
    if g is None:
        return
    fields = _tune_fields(result)
    fig = new_figure((6.2 * len(fields), 5.6))
    axes = fig.subplots(1, len(fields))
    for ax, (z, label, cmap, vmin, vmax) in zip(axes, fields, strict=True):
        _tune_panel(fig, ax, result, z, label, cmap, vmin, vmax, psi=fields[0][0])
    handles = _tune_legend(result)
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=min(4, len(handles)),
        fontsize="small",
        frameon=False,
    )
    axes[0].set_title("max Ψ of all cycles from start-up", fontsize="medium")
    axes[1].set_title("throughput where every cycle keeps psi_max", fontsize="medium")
    method = {
        "instant": "closed form, instant switching",
        "ramp-map": "ramp cycle map",
        "plant": "event-driven plant",
    }.get(result.method, result.method)
    fig.suptitle(f"{result.scenario_name}: pulse timing ({method})", fontsize="large")
    save_png(fig, path)


def _tune_fields(result) -> list[tuple[np.ndarray, str, str, float | None, float | None]]:
    """The panels' fields (z, colour-bar label, colour map, vmin, vmax): max Ψ, throughput where
    feasible and, with samples, the feasible share; cells not evaluated are NaN."""
    g = result.grid
    robust = result.samples > 0
    psi = np.where(g.done, g.max_psi_quantile if robust else g.max_psi, np.nan)
    thr = np.where(g.done, g.throughput_mean_kg_s if robust else g.mean_throughput_kg_s, np.nan)
    psi_label = (
        f"max Ψ, {g.share:.0%} quantile of {result.samples} samples" if robust else "max Ψ over all cycles"
    )
    thr_label = (
        f"mean throughput of {result.samples} samples (kg/s)" if robust else "steady mean throughput (kg/s)"
    )
    thr_feasible = np.where(g.feasible, thr, np.nan)
    fields = [(psi, psi_label, "viridis", 0.0, 1.0), (thr_feasible, thr_label, "cividis", None, None)]
    if robust:
        share = np.where(g.done, g.feasible_share, np.nan)
        fields.append((share, "share of samples with Ψ <= psi_max", "Greens", 0.0, 1.0))
    return fields


def _tune_panel(fig, ax, result, z, label, cmap, vmin, vmax, *, psi: np.ndarray) -> None:
    """One panel: the field, the hatched infeasible cells, the psi_max contour and both schedules."""
    g = result.grid
    x_e, y_e = _edges(g.t_op_s), _edges(g.t_idle_s)
    ax.set_facecolor("0.93")
    mesh = ax.pcolormesh(x_e, y_e, z, cmap=cmap, vmin=vmin, vmax=vmax, shading="flat")
    fig.colorbar(mesh, ax=ax, label=label, shrink=0.92)
    if (~g.feasible & g.done).any():
        ax.contourf(
            g.t_op_s,
            g.t_idle_s,
            (~g.feasible).astype(float),
            levels=[0.5, 1.5],
            colors="none",
            hatches=["//"],
        )
    if np.isfinite(psi).sum() >= 4:
        level = result.psi_max
        ax.contour(g.t_op_s, g.t_idle_s, psi, levels=[level], colors="white", linewidths=2.6)
        ax.contour(g.t_op_s, g.t_idle_s, psi, levels=[level], colors="black", linewidths=1.0, linestyles="--")
    if result.baseline is not None and result.baseline.t_op_s is not None:
        ax.plot(result.baseline.t_op_s, result.baseline.t_idle_s, "o", ms=11, mfc="none", mec="red", mew=2.2)
    if result.recommended is not None and result.recommended.t_op_s is not None:
        ax.plot(
            result.recommended.t_op_s,
            result.recommended.t_idle_s,
            "*",
            ms=19,
            mfc="white",
            mec="black",
            mew=1.3,
        )
    ax.set_xlabel("operation time t_op (s)")
    ax.set_ylabel("idle time t_idle (s)")
    ax.set_xlim(x_e[0], x_e[-1])
    ax.set_ylim(y_e[0], y_e[-1])


def _tune_legend(result) -> list:
    """Legend handles: the psi_max contour, the hatching and the two schedules where there are any."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    g = result.grid
    handles = [
        Line2D([], [], color="black", ls="--", lw=1.2, label=f"max Ψ = psi_max = {result.psi_max:g}"),
        Patch(
            facecolor="0.93",
            edgecolor="0.3",
            hatch="//",
            label=(
                f"infeasible: Ψ > psi_max in a cycle for more than {1 - g.share:.0%} of the samples"
                if result.samples > 0
                else "infeasible: Ψ > psi_max in a cycle"
            ),
        ),
    ]
    if result.baseline is not None and result.baseline.t_op_s is not None:
        b = result.baseline
        label = f"Eqs. 33-34: {b.t_op_s:.1f} s / {b.t_idle_s:.1f} s, {b.throughput_mean_kg_s:.3f} kg/s"
        handles.append(Line2D([], [], marker="o", ls="", ms=9, mfc="none", mec="red", mew=2.0, label=label))
    if result.recommended is not None and result.recommended.t_op_s is not None:
        r = result.recommended
        label = f"recommended: {r.t_op_s:.1f} s / {r.t_idle_s:.1f} s, {r.throughput_mean_kg_s:.3f} kg/s"
        handles.append(Line2D([], [], marker="*", ls="", ms=14, mfc="white", mec="black", label=label))
    return handles


def _fig6_axes(ax, rows: list[dict[str, Any]], label: str, colour: str, threshold_m2: float | None = None):
    area = np.array([r["gap_area_m2"] for r in rows])
    v_real = np.array([r["realised_gap_velocity_m_s"] for r in rows]) * 1e3
    v_st = np.array([r["gap_velocity_m_s"] for r in rows]) * 1e3
    region = np.array([r["region"] for r in rows])
    ax.plot(area, v_real, "-", color=colour, lw=2.2, label="realised v_gap (ṁ_II/(ρ_b·A_gap) in region II)")
    second = region == "II"
    if second.any():
        ax.plot(area, v_st, "--", color=colour, lw=1.0, label="v_st,gap of the gap alone (Eq. 14)")
    if threshold_m2 is not None:
        ax.axvline(
            threshold_m2,
            color=colour,
            ls=":",
            lw=1.5,
            label=f"paper (Fig. 6): bridging below {threshold_m2:g} m²",
        )
    return area, region


def _shade_regions(ax, area: np.ndarray, region: np.ndarray) -> None:
    """Bands of bridging, region I and region II along A_gap (boundaries halfway between points)."""
    edges = _edges(area) if area.size > 1 else np.array([area[0] - 0.01, area[0] + 0.01])
    start = 0
    names = {"bridging": "bridging (v = 0)", "I": "region I: gap-limited", "II": "region II: outlet-limited"}
    shown = set()
    for i in range(1, area.size + 1):
        if i == area.size or region[i] != region[start]:
            name = str(region[start])
            ax.axvspan(
                edges[start],
                edges[i],
                color=REGION_COLOURS[name],
                alpha=0.8,
                lw=0,
                label=names[name] if name not in shown else None,
                zorder=0,
            )
            shown.add(name)
            start = i


def plot_fig6(
    path,
    curves: Sequence[tuple[str, list[dict[str, Any]]]],
    *,
    title: str,
    thresholds_m2: Sequence[float | None] | None = None,
    paper_axis_top_m_s: float | None = None,
    readings: Sequence[Sequence[tuple[float, float]] | None] | None = None,
) -> None:
    """The Fig. 6 picture: steady gap velocity against A_gap, bridging, region I and II marked.

    ``curves`` are (label, sweep rows over hopper.gap_width) pairs; each gets its
    own panel with its regions shaded. What the paper's text gives of its Fig. 6 is drawn
    where asked: each panel's bridging threshold (``thresholds_m2``, a dotted vertical) and
    the top of the figure's velocity axis (``paper_axis_top_m_s``, a dash-dot horizontal; the
    text gives the axis, 0 to 0.03 m/s, and no points). ``readings`` are (A_gap m², v m/s)
    points per panel read off the figure, which are not in the text: they are drawn only
    where given, labelled as a hypothetical reading.
    """
    fig = new_figure((5.4 * len(curves) if len(curves) > 1 else 7.5, 5.4))
    axes = np.atleast_1d(fig.subplots(1, len(curves), squeeze=False)[0])
    for k, (ax, (label, rows)) in enumerate(zip(axes, curves, strict=True)):
        rows = sorted(rows, key=lambda r: r["gap_area_m2"])
        thr = None if thresholds_m2 is None else thresholds_m2[k]
        area, region = _fig6_axes(ax, rows, label, "black", thr)
        _shade_regions(ax, area, region)
        if paper_axis_top_m_s is not None:
            ax.axhline(
                paper_axis_top_m_s * 1e3,
                color="0.35",
                ls="-.",
                lw=1.0,
                label=f"paper (Fig. 6): axis to {paper_axis_top_m_s * 1e3:g} mm/s (the text gives no points)",
            )
        read = None if readings is None else readings[k]
        if read:
            ax.plot(
                [a for a, _ in read],
                [v * 1e3 for _, v in read],
                "x",
                color="tab:red",
                ms=8,
                mew=2,
                label="a hypothetical reading of Fig. 6 (not in the paper's text)",
            )
        ax.set_xlabel("annular gap area A_gap (m²)")
        ax.set_ylabel("steady gap velocity (mm/s)")
        ax.set_xlim(0.0, float(area.max()) * 1.06)
        top = max(float(np.nanmax([r["gap_velocity_m_s"] for r in rows])) * 1e3 * 1.12, 1.0)
        if paper_axis_top_m_s is not None:
            top = max(top, paper_axis_top_m_s * 1e3 * 1.08)
        if read:
            top = max(top, max(v for _, v in read) * 1e3 * 1.12)
        ax.set_ylim(0.0, top)
        ax.grid(True, alpha=0.3)
        ax.set_title(label, fontsize="medium")
    # One legend for all panels, below them, so that it covers no curve.
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize="small", frameon=False)
    fig.suptitle(title, fontsize="large")
    save_png(fig, path)


def _without_gap(name: str) -> str:
    """A scenario's name without the gap width it names (a sweep of the gap replaces it).

    >>> _without_gap("Rig A (Coperion), 160 mm gap")
    'Rig A (Coperion)'
    >>> _without_gap("Rig B, 90 mm gap, 273 mm outlet")
    'Rig B, 273 mm outlet'
    >>> _without_gap("my hopper")
    'my hopper'
    """
    return re.sub(r",?\s*\d+(?:\.\d+)?\s*mm (?:annular )?gap", "", name).strip(" ,")


def plot_sweep(path, result) -> bool:
    """A plot of a :class:`pulsectl.analysis.sweep.SweepResult`; False where there is none to draw.

    One varied key: throughput, t_op/t_idle and the schedule's max Ψ against it
    (the Fig. 6 picture instead for ``hopper.gap_width``); two keys: a map of the
    throughput; more: none.
    """
    v = result.variations
    rows = [r for r in result.rows if r is not None]
    if not rows:
        return False
    if len(v) == 1 and v[0].key == "hopper.gap_width":
        mm = [w * 1e3 for w in v[0].si if w is not None]
        label = f"{_without_gap(result.scenario.name)}: gap width swept {min(mm):g}-{max(mm):g} mm"
        plot_fig6(path, [(label, rows)], title="Fig. 6: steady gap velocity against A_gap")
        return True
    done = [(idx, r) for idx, r in zip(result.points, result.rows, strict=True) if r is not None]
    if len(v) == 1:
        numeric = all(x is not None for x in v[0].si)
        x = np.array([v[0].si[i[0]] if numeric else i[0] for i, _ in done], dtype=float)
        fig = new_figure((8.0, 8.0))
        ax_q, ax_t, ax_p = fig.subplots(3, 1, sharex=True)

        def col(name):
            return np.array([np.nan if r[name] is None else r[name] for _, r in done], dtype=float)

        ax_q.plot(x, col("mean_throughput_kg_s"), "o-", label="Eqs. 27-34, closed form")
        ax_q.plot(x, col("schedule_throughput_kg_s"), "s--", label="schedule with the drive's ramps")
        ax_q.set_ylabel("mean throughput (kg/s)")
        ax_q.legend(fontsize="small")
        ax_t.plot(x, col("t_op_s"), "o-", label="t_op (Eq. 33)")
        ax_t.plot(x, col("t_idle_s"), "s-", label="t_idle (Eq. 34)")
        ax_t.set_ylabel("time (s)")
        ax_t.legend(fontsize="small")
        ax_p.plot(x, col("schedule_max_psi"), "o-", color="tab:purple")
        psi_max = result.scenario.control.psi_max
        ax_p.axhline(psi_max, color="tab:red", ls="--", label=f"psi_max = {psi_max:g}")
        ax_p.set_ylabel("max Ψ of the schedule")
        ax_p.set_ylim(0.0, 1.05)
        ax_p.legend(fontsize="small")
        ax_p.set_xlabel(f"{v[0].key} ({v[0].unit})" if v[0].unit else v[0].key)
        if not numeric:
            ax_p.set_xticks(range(len(v[0].written)), [str(w) for w in v[0].written])
        for ax in (ax_q, ax_t, ax_p):
            ax.grid(True, alpha=0.3)
        fig.suptitle(f"{result.scenario.name}: sweep of {v[0].key}")
        save_png(fig, path)
        return True
    if len(v) == 2 and all(x is not None for var in v for x in var.si):
        z = np.full((len(v[1].si), len(v[0].si)), np.nan)
        for (i, j), r in done:
            z[j, i] = r["mean_throughput_kg_s"]
        fig = new_figure((8.0, 6.0))
        ax = fig.subplots()
        mesh = ax.pcolormesh(
            _edges(np.array(v[0].si)), _edges(np.array(v[1].si)), z, cmap="cividis", shading="flat"
        )
        fig.colorbar(mesh, ax=ax, label="mean throughput (kg/s)")
        ax.set_xlabel(f"{v[0].key} ({v[0].unit})" if v[0].unit else v[0].key)
        ax.set_ylabel(f"{v[1].key} ({v[1].unit})" if v[1].unit else v[1].key)
        fig.suptitle(f"{result.scenario.name}: sweep of {v[0].key} and {v[1].key}")
        save_png(fig, path)
        return True
    return False


def plot_pulsed_vs_continuous(
    path, results: dict, *, styles: dict[str, dict], title: str, psi_window_s: float
):
    """Ψ over the first ``psi_window_s`` of each run and the discharged mass over the whole run.

    ``results`` maps a run's name to its :class:`pulsectl.simulation.run.SimulationResult`;
    only the runs named in ``styles`` are drawn, each with its Matplotlib line style;
    a style with ``"psi": False`` is drawn in the discharged mass only (a run whose
    Ψ matches another's).
    """
    fig = new_figure((11.0, 7.0))
    ax_psi, ax_m = fig.subplots(2, 1)
    for name, style in styles.items():
        style = dict(style)
        draw_psi = style.pop("psi", True)
        res = results[name]
        t = np.asarray(res.trace["t_s"], dtype=float)
        if draw_psi:
            first = t <= psi_window_s
            ax_psi.plot(t[first], np.asarray(res.trace["psi"], dtype=float)[first], label=name, **style)
        ax_m.plot(
            t / 3600.0,
            np.asarray(res.trace["discharged_kg"], dtype=float) / 1e3,
            label=f"{name}: {res.summary['mean_throughput_kg_s']:.3f} kg/s",
            **style,
        )
    psi_max = next(iter(results.values())).summary["psi_max"]
    ax_psi.axhline(psi_max, color="black", ls=":", lw=1.2, label=f"Ψ_max = {psi_max:g}")
    ax_psi.set_xlabel(f"time (s), the first {psi_window_s:g} s")
    ax_psi.set_ylabel("filling degree Ψ below the gap")
    ax_psi.set_ylim(0.0, 1.3)
    ax_psi.legend(loc="upper right", fontsize="small", ncols=3)
    ax_m.set_xlabel("time (h)")
    ax_m.set_ylabel("discharged (t)")
    ax_m.legend(loc="lower right", fontsize="small")
    for ax in (ax_psi, ax_m):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    save_png(fig, path)
