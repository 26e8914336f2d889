"""Every answer the README promises stays what it was when it was recorded.

The files in ``tests/golden/`` are the outputs of ``design --json`` for every
shipped scenario, ``simulate --json`` for rig A 160 mm with and without drive
ramps, ``tune --json`` and ``sweep --json`` for the README's examples, recorded
from the code at commit 2af7b71, before this round's restructuring; the one
exception is ``design_rig_a_gap160_shear_test``, recorded with its scenario when
it was added (and held against rig A's design in ``tests/pulsectl/test_shear_test.py``), and
``design_rig_a_gap160_truth``, ``design_rig_a_gap160_ramps3s_uncertain`` and
``design_rig_a_gap160_adaptive``, recorded with their scenarios (their designs are those of
rig A and of its 3 s ramp case: a truth is the plant's alone, and [sensors], [uncertainty] and
the control mode take no part in a design). A change of
layout must leave them as they are, to round-off; a change that means to alter
an answer says so here, with the key and the reason.

New keys may appear (the output grows); a recorded key may not vanish or
change its value. To re-record after a deliberate change of an answer, run
``python tests/test_answers_unchanged.py --record`` and say why in the commit.

Issue 21 changed two answers of the three design files that carry them (``..._shear_test``,
``..._truth``, ``..._ramps3s_uncertain``): ``mass_flow.theta_max_cone_deg`` (24.24° → 23.45°) and
the funnel-flow line of ``warnings``, because φ_e now comes from Tomas's stationary yield locus at
the outlet's major stress (58.5°) instead of defaulting to φ_st (40°). The shear-test file's two
``std_error`` values moved in their eighth digit on re-recording (this machine's round-off).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from golden_compare import GOLDEN, differences

ROOT = Path(__file__).resolve().parents[1]


def _cases() -> list[tuple[str, list[str]]]:
    cases = [
        (f"design_{p.stem}", ["design", f"scenarios/{p.name}", "--json"])
        for p in sorted((ROOT / "scenarios").glob("*.toml"))
    ]
    cases += [
        (
            "simulate_rig_a_gap160",
            ["simulate", "scenarios/rig_a_gap160.toml", "--json", "--no-progress"],
        ),
        (
            "simulate_rig_a_gap160_ramps3s",
            ["simulate", "scenarios/rig_a_gap160_ramps3s.toml", "--json", "--no-progress"],
        ),
        ("tune_rig_a_gap160_ramps3s", ["tune", "scenarios/rig_a_gap160_ramps3s.toml", "--json"]),
        (
            "sweep_rig_a_gap160_gap_width",
            ["sweep", "scenarios/rig_a_gap160.toml", "--vary", "hopper.gap_width=40mm:290mm:26", "--json"],
        ),
    ]
    return cases


def _run(argv: list[str], capsys) -> dict:
    from pulsectl.cli import main

    assert main(argv) == 0, argv
    return json.loads(capsys.readouterr().out)


def _own_tolerances(recorded: dict) -> dict:
    """Keys held to another tolerance than round-off (golden_compare's fitted values aside), and why.

    ``tune``'s unrounded optimum is the iterate where minimize_scalar (bounded) stopped, at
    ``xatol = 1e-4·t_op`` of Eqs. 33-34 (pulsectl/analysis/tuning.py): a last-digit change of one
    evaluation may end it elsewhere within that, and take another number of evaluations. The
    recommended schedule, rounded to 0.1 s, and its throughput stay held to round-off. t_idle follows
    t_op along the Ψ_max boundary in the ratio t_idle/t_op to first order, hence 1e-4·t_idle.
    """
    baseline = recorded.get("baseline")
    if "optimum_unrounded" not in recorded or not isinstance(baseline, dict):
        return {}
    xatol_s = 1e-4 * baseline["t_op_s"]
    return {
        "optimum_unrounded.t_op_s": (0.0, xatol_s),
        "optimum_unrounded.t_idle_s": (0.0, 1e-4 * baseline["t_idle_s"]),
        "evaluations": None,
    }


@pytest.mark.parametrize(("name", "argv"), _cases(), ids=[c[0] for c in _cases()])
def test_answer_is_the_recorded_one(name, argv, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    recorded = json.loads((GOLDEN / f"{name}.json").read_text(encoding="utf-8"))
    found = differences(recorded, _run(argv, capsys), name, tolerances=_own_tolerances(recorded))
    assert not found, "\n".join(found[:20])


def test_the_comparison_can_fail():
    """The comparison itself sees a vanished key, a moved number and a changed string."""
    recorded = {"a": 1.0, "b": {"c": [1, 2]}, "d": "x", "e": None}
    assert differences(recorded, recorded) == []
    assert differences(recorded, {**recorded, "f": 3}) == []  # a new key is allowed
    assert differences(recorded, {"b": {"c": [1, 2]}, "d": "x", "e": None}) == [".a: vanished"]
    assert differences(recorded, {**recorded, "a": 1.0 + 1e-6}) == [".a: was 1.0, is 1.000001"]
    assert differences(recorded, {**recorded, "b": {"c": [1, 3]}}) == [".b.c[1]: was 2, is 3"]
    assert differences(recorded, {**recorded, "d": "y"}) == [".d: was 'x', is 'y'"]
    assert differences(recorded, {**recorded, "e": 0.0}) == [".e: was None, is 0.0"]
    assert differences(recorded, {**recorded, "a": 1.0 + 1e-6}, tolerances={".a": None}) == []
    assert differences(recorded, {**recorded, "a": 1.0 + 1e-6}, tolerances={"a": (0.0, 2e-6)}) == []


def test_a_fitted_value_is_held_to_a_fraction_of_its_standard_error():
    """{"value", "std_error"}: value within 1e-3·se, se within 1e-3 of itself, rms by its own spread."""
    fit = {"phi": {"value": 30.0, "std_error": 0.1}, "rms_residual_pa": 14.0, "n_points": 15}
    moved = json.loads(json.dumps(fit))
    moved["phi"] |= {"value": 30.0 + 0.5e-4, "std_error": 0.1 * (1 + 1e-8)}  # the seen 1e-8 of an se
    moved["rms_residual_pa"] = 14.0 * (1 + 1e-5)  # 1e-3 of 1/sqrt(2·14) = 1.9e-4 allowed
    assert differences(fit, moved) == []
    moved["phi"]["value"] = 30.0 + 2e-4  # 2e-3 of its standard error
    moved["phi"]["std_error"] = 0.1 * (1 + 2e-3)
    moved["rms_residual_pa"] = 14.0 * (1 + 1e-3)
    assert [d.split(":")[0] for d in differences(fit, moved)] == [
        ".phi.value",
        ".phi.std_error",
        ".rms_residual_pa",
    ]
    # A mass balance error is round-off of the run's mass: 1e-9 of initial_mass_kg.
    run = {"initial_mass_kg": 1877.5, "mass_balance_error_kg": -7e-9}
    assert differences(run, {**run, "mass_balance_error_kg": 1e-6}) == []
    assert differences(run, {**run, "mass_balance_error_kg": 3e-6}) != []


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    import contextlib
    import io
    import os

    from pulsectl.cli import main

    os.chdir(ROOT)
    for name, argv in _cases():
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            assert main(argv) == 0, argv
        (GOLDEN / f"{name}.json").write_text(buffer.getvalue())
        print(f"recorded {name}")
