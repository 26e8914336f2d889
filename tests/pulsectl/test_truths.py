"""``pulsectl simulate --truths N``: truths drawn from ``[uncertainty]``, the nominal controller on each.

Oracles: Eqs. 32-34 in closed form (with 0 s ramps and only the volume below the gap drawn,
the nominal timer fills a truth to Ψ_max·V/V_true, and keeps Ψ_max exactly where V_true >= V),
the draws of ``pulsectl tune`` (the same seeded samples), a single ``simulate`` of each
truth's ``[truth]`` keys, and a pool that gives what the serial run gives.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pulsectl.analysis.parallel import PoolRunner, SerialRunner
from pulsectl.analysis.truths import run_truth, simulate_truths, truth_values
from pulsectl.analysis.uncertainty import sample_parameters
from pulsectl.cli import main
from pulsectl.commands.options import EXIT_INTERRUPTED
from pulsectl.errors import ScenarioError
from pulsectl.files import dumps_toml
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.simulation.run import NullRecorder, Simulation, simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
UNCERTAIN = ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"
#: The SI units of the parameters UNCERTAIN draws.
UNITS = {"permeation_size": "m", "volume_below_gap": "m^3", "amplitude": "m", "v_c": "m/s", "k_inf": ""}


def volume_only(spread="20 %", seed=3):
    base = load_scenario(RIG_A_160)
    over = {"uncertainty.volume_below_gap": spread, "uncertainty.seed": seed}
    return parse_scenario(apply_overrides(base.raw, over), source="rig A, volume uncertain")


def test_the_nominal_timer_on_drawn_volumes_peaks_as_eqs_32_34_predict():
    s = volume_only()
    batch = simulate_truths(s, 12, runner=SerialRunner(), until_s=1800.0)
    v_nominal = s.hopper.hopper_volume_m3
    v_true = np.array([r.parameters["volume_below_gap"] for r in batch.rows])
    # Independent: t_op of Eq. 33 fills (ṁ_I − ṁ_II)·t_op = 0.8·ρ·V_nominal; Ψ = that over ρ·V_true,
    # capped at 1 (the gap is throttled once the volume is full).
    expected = np.minimum(0.8 * v_nominal / v_true, 1.0)
    assert_allclose([r.max_psi for r in batch.rows], expected, rtol=1e-9)
    within = v_true >= v_nominal * (1.0 - 1e-12)
    assert [r.within_psi_max for r in batch.rows] == within.tolist()
    assert batch.summary()["within_psi_max"] == int(within.sum())
    assert 0 < within.sum() < len(within)  # the draws fall on both sides
    # The flows do not depend on V: every truth's ṁ_II is the nominal one.
    m2 = Simulation(s).design.outlet.mass_flow_kg_s
    assert_allclose([r.true_outlet_mass_flow_kg_s for r in batch.rows], m2, rtol=1e-12)


def test_the_truths_are_the_draws_of_tune_and_the_seed_reproduces_them():
    s = volume_only()
    a = simulate_truths(s, 6, runner=SerialRunner(), until_s=600.0)
    b = simulate_truths(s, 6, runner=SerialRunner(), until_s=600.0)
    assert a.rows == b.rows
    draws = sample_parameters(s, samples=6)
    assert_allclose([r.parameters["volume_below_gap"] for r in a.rows], draws.values[:, 0], rtol=0)
    other = simulate_truths(s, 6, runner=SerialRunner(), seed=4, until_s=600.0)
    reseeded = sample_parameters(volume_only(seed=4), samples=6)
    assert_allclose([r.parameters["volume_below_gap"] for r in other.rows], reseeded.values[:, 0], rtol=0)
    assert other.rows != a.rows


def test_each_truth_is_the_run_of_its_truth_keys():
    s = load_scenario(UNCERTAIN)
    batch = simulate_truths(s, 3, runner=SerialRunner(), until_s=900.0)
    for i, row in enumerate(batch.rows):
        # Independent of with_values: the draw written in SI as in a file, parsed by the loader.
        written = {
            k: f"{v!r} {UNITS[k.rpartition('.')[2]]}" if UNITS[k.rpartition(".")[2]] else v
            for k, v in truth_values(batch.draws, i).items()
        }
        alone = parse_scenario(apply_overrides(s.raw, written), source="one truth")
        for name, value in row.parameters.items():
            section = {"permeation_size": "powder", "volume_below_gap": "hopper", "amplitude": "drive"}.get(
                name
            )
            if section is not None:
                assert alone.raw["truth"][section][name].startswith(repr(value))
        r = simulate(alone, until_s=900.0).summary
        assert row.max_psi == pytest.approx(r["max_psi"], rel=1e-12, abs=1e-12)
        assert row.mean_throughput_kg_s == pytest.approx(r["mean_throughput_kg_s"], rel=1e-12)
        assert row.throughput_ratio == pytest.approx(r["truth"]["throughput_ratio"], rel=1e-12)
        assert row.cycles == r["cycles"]


def test_a_pool_gives_the_rows_of_the_serial_run_in_order():
    s = volume_only()
    serial = simulate_truths(s, 5, runner=SerialRunner(), until_s=600.0)
    with PoolRunner(2) as pool:
        pooled = simulate_truths(s, 5, runner=pool, until_s=600.0)
    assert pooled.rows == serial.rows


def test_ctrl_c_inside_a_truths_run_stops_the_batch(ctrl_c_at_plant_step):
    """In-process, a Ctrl-C lands inside some truth's plant run: the batch stops (Interrupted, as
    between two runs), instead of that truth counting as one cut short and the next one starting."""
    s = volume_only()
    (whole,) = simulate_truths(s, 1, runner=SerialRunner(), until_s=600.0).rows
    taken = ctrl_c_at_plant_step(10)
    stopped = simulate_truths(s, 3, runner=SerialRunner(), until_s=600.0)
    assert whole.status == "until" and stopped.status == "interrupted" and stopped.rows == ()
    assert taken[0] == 10  # nothing ran after the Ctrl-C


def test_ctrl_c_keeps_the_truths_that_finished(ctrl_c_at_plant_step, tmp_path, capsys):
    """A Ctrl-C in the second truth: the first is kept, as it is in the whole batch; with --out the
    table of the finished truths is written (whole), and no truths.json (an earlier batch's is
    removed, not left beside it), exit status 130."""
    s = volume_only()
    whole = simulate_truths(s, 3, runner=SerialRunner(), until_s=600.0)
    one = ctrl_c_at_plant_step(10**9)
    simulate_truths(s, 1, runner=SerialRunner(), until_s=600.0)
    steps_of_first = one[0]
    ctrl_c_at_plant_step(steps_of_first + 10)
    stopped = simulate_truths(s, 3, runner=SerialRunner(), until_s=600.0)
    assert stopped.status == "interrupted" and stopped.rows == whole.rows[:1]
    assert stopped.summary()["truths"] == 1 and stopped.summary()["truths_drawn"] == 3

    path = tmp_path / "volume.toml"
    path.write_text(dumps_toml(s.raw), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--truths", "2", "--until", "600 s", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["truths.csv", "truths.json"]  # an earlier batch's
    capsys.readouterr()
    ctrl_c_at_plant_step(steps_of_first + 10)
    argv = ["simulate", str(path), "--truths", "3", "--until", "600 s", "--out", str(out)]
    assert main(argv) == EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "interrupted; wrote 1 of 3 truths" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["truths.csv"]
    lines = (out / "truths.csv").read_text().splitlines()
    assert len(lines) == 2 and lines[1].split(",")[0] == "1"


def test_a_run_without_a_recorder_keeps_no_trace():
    r = Simulation(load_scenario(RIG_A_160), until_s=600.0, recorder=NullRecorder()).run()
    assert r.trace is None and r.events is None and r.rows > 0 and r.summary["cycles"] >= 7


def test_a_truth_far_in_the_tail_runs_to_empty():
    """d_eff at −81 %: a 29 h discharge. Late in it, a ramp's balance crossing lay closer than the
    clock's resolution; the plant found it again and again and stopped on its event budget."""
    s = load_scenario(UNCERTAIN)
    tail = {
        "truth.powder.permeation_size": "6.159491458236913e-06 m",
        "truth.vibration.k_inf": 0.05828064437184792,
        "truth.vibration.v_c": "0.03631737779823235 m/s",
        "truth.hopper.volume_below_gap": "0.03798429159061273 m^3",
        "truth.drive.amplitude": "0.0010661236482810553 m",
    }
    row = run_truth(parse_scenario(apply_overrides(s.raw, tail), "tail truth"), 25, {}, None)
    assert row.status == "empty" and row.duration_s > 1e5
    assert row.throughput_ratio == pytest.approx(1.0, abs=0.02)


def test_no_uncertainty_is_a_one_line_error():
    with pytest.raises(ScenarioError, match=r"--truths draws from an \[uncertainty\] section"):
        simulate_truths(load_scenario(RIG_A_160), 3, runner=SerialRunner())


def test_the_cli_prints_the_table_and_writes_the_files(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "truths"
    argv = ["simulate", "scenarios/rig_a_gap160_ramps3s_uncertain.toml", "--truths", "4", "--until", "10 min"]
    assert main([*argv, "--seed", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 truths drawn from [uncertainty] (seed 2, normal)" in text
    assert "keep max Ψ <= 0.8" in text
    with open(out / "truths.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and "permeation_size" in rows[0] and "throughput_ratio" in rows[0]
    saved = json.loads((out / "truths.json").read_text())
    assert saved["summary"]["truths"] == 4 and saved["summary"]["seed"] == 2
    assert main([*argv, "--seed", "2", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)  # strict JSON
    assert printed == saved
    assert [r["max_psi"] for r in printed["truths"]] == [float(r["max_psi"]) for r in rows]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--seed", "3"], "--seed needs --truths"),
        (["--truths", "0"], "--truths must be >= 1, got 0"),
        (["--truths", "2", "--bus", "virtual"], "--bus virtual is for one run"),
        (["--truths", "2", "--sample-interval", "1 s"], "--sample-interval is for one run"),
    ],
)
def test_bad_truth_options_are_one_line(extra, message, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert main(["simulate", "scenarios/rig_a_gap160_ramps3s_uncertain.toml", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
