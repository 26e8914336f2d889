"""The runners give the same results in the same order: in-process, a local process pool, and Dask.

The Dask cluster is a ``LocalCluster`` of two worker processes bound to
127.0.0.1 only (no dashboard), shared by the module and closed after it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from pulsectl.analysis.parallel import (
    DaskRunner,
    Interrupted,
    PoolRunner,
    SchedulerError,
    SerialRunner,
    _collect,
    split,
)
from pulsectl.analysis.sweep import parse_vary, sweep
from pulsectl.analysis.tuning import ScheduleEvaluator
from pulsectl.analysis.uncertainty import sample_inputs, sample_parameters
from pulsectl.cli import EXIT_ERROR, main
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario

distributed = pytest.importorskip("dask.distributed")

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
RIG_A_RAMPS = ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"


@pytest.fixture(scope="module")
def cluster():
    c = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    yield c
    c.close()


@pytest.fixture
def dask_runner(cluster):
    runner = DaskRunner(cluster.scheduler_address)
    yield runner
    runner.close()


@pytest.fixture(scope="module")
def evaluator_inputs():
    base = load_scenario(RIG_A_RAMPS)
    s = parse_scenario(
        apply_overrides(base.raw, {"uncertainty.permeation_size": "15 %", "uncertainty.samples": 9}),
        source="u",
    )
    return sample_inputs(s, sample_parameters(s))


def schedules():
    t_op, t_idle = np.meshgrid(np.linspace(6.0, 39.0, 6), np.linspace(18.0, 120.0, 5))
    return t_op.ravel(), t_idle.ravel()


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_sweep_on_dask_equals_the_local_sweep_in_order(dask_runner):
    s = load_scenario(RIG_A_160)
    variations = [parse_vary("hopper.gap_width=40mm:290mm:12"), parse_vary("drive.ramp_up=0 s,3 s")]
    local = sweep(s, variations)
    remote = sweep(s, variations, runner=dask_runner, chunk_points=5)
    assert remote.status == "ok" and remote.points == local.points
    assert remote.rows == local.rows


def test_schedule_evaluations_on_dask_and_a_pool_equal_in_process(dask_runner, evaluator_inputs):
    t_op, t_idle = schedules()
    serial = ScheduleEvaluator(evaluator_inputs, method="ramp-map", psi_max=0.8)
    expected = serial.evaluate(t_op, t_idle)
    on_dask = ScheduleEvaluator(evaluator_inputs, method="ramp-map", psi_max=0.8, runner=dask_runner)
    assert len(on_dask.chunks) == 2
    assert_same(on_dask.evaluate(t_op, t_idle, point_chunks=3), expected)
    np.testing.assert_array_equal(on_dask.boundary(t_op[:4], 120.0), serial.boundary(t_op[:4], 120.0))
    with PoolRunner(2) as pool:
        on_pool = ScheduleEvaluator(evaluator_inputs, method="ramp-map", psi_max=0.8, runner=pool)
        assert_same(on_pool.evaluate(t_op, t_idle, point_chunks=4), expected)


def test_sweep_command_on_the_cluster(cluster, capsys):
    argv = [
        "sweep",
        str(RIG_A_160),
        "--vary",
        "hopper.gap_width=90mm,160mm",
        "--scheduler",
        cluster.scheduler_address,
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"dask at {cluster.scheduler_address}" in out and "160 mm" in out


def test_an_unreachable_scheduler_is_a_one_line_error(capsys, monkeypatch):
    import pulsectl.analysis.parallel

    monkeypatch.setattr(pulsectl.analysis.parallel, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(SchedulerError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        DaskRunner("tcp://127.0.0.1:9", timeout_s=1.0)
    argv = ["sweep", str(RIG_A_160), "--vary", "hopper.gap_width=90mm", "--scheduler", "tcp://127.0.0.1:9"]
    assert main(argv) == EXIT_ERROR
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def test_ctrl_c_while_collecting_cancels_the_rest_and_keeps_what_is_done():
    futures = [_Done(i * i) for i in range(5)]
    cancelled = []

    def as_completed(fs):
        yield fs[3]
        yield fs[0]
        raise KeyboardInterrupt

    with pytest.raises(Interrupted) as info:
        _collect(futures, as_completed, cancelled.extend, None)
    assert info.value.done == [True, False, False, True, False]
    assert info.value.results[3] == 9 and info.value.results[0] == 0
    assert cancelled == [futures[1], futures[2], futures[4]]


def test_split_covers_in_order():
    parts = split(11, 4)
    assert [p.start for p in parts] == [0, 3, 6, 9] and parts[-1].stop == 11
    assert split(2, 8) == [slice(0, 1), slice(1, 2)]
    assert SerialRunner().map(divmod, [(7, 2), (9, 4)]) == [(3, 1), (2, 1)]


def _write_pid_then_finish(folder: str) -> int:
    """A long pool task: says it runs (its pid), sleeps, then says it finished."""
    import time

    path = Path(folder)
    (path / f"running.{os.getpid()}").write_text("")
    time.sleep(20.0)
    (path / "finished").write_text("")
    return os.getpid()


def test_ctrl_c_stops_the_pool_tasks_that_are_running(tmp_path, monkeypatch):
    """Ctrl-C while a pool task runs: the task is stopped, not waited for (it never writes "finished")."""
    import concurrent.futures

    real = concurrent.futures.as_completed

    def as_completed(fs):
        # Ctrl-C once the task is seen running in its worker.
        for _ in range(600):
            if list(tmp_path.glob("running.*")):
                raise KeyboardInterrupt
            time.sleep(0.05)
        yield from real(fs)

    monkeypatch.setattr(concurrent.futures, "as_completed", as_completed)
    runner = PoolRunner(1)
    with pytest.raises(Interrupted) as info:
        runner.map(_write_pid_then_finish, [(str(tmp_path),)])
    runner.close()
    assert info.value.done == [False]
    (running,) = tmp_path.glob("running.*")
    pid = int(running.suffix[1:])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the worker is gone
    assert not (tmp_path / "finished").exists()


def test_idle_workers_stopped_on_ctrl_c_die_quietly(monkeypatch, capfd):
    """Workers forked under the command's SIGTERM handler, idle, then stopped on Ctrl-C: no worker
    prints a traceback (each inherited the handler, which raised KeyboardInterrupt in its loop)."""
    import concurrent.futures

    from pulsectl.commands.options import stop_on_signal

    def ctrl_c_at_once(fs):
        raise KeyboardInterrupt
        yield  # a generator, as as_completed is

    with stop_on_signal():
        runner = PoolRunner(2)
        assert runner.map(pow, [(2, 3), (3, 2), (2, 2)]) == [8, 9, 4]  # the workers are up, now idle
        monkeypatch.setattr(concurrent.futures, "as_completed", ctrl_c_at_once)
        with pytest.raises(Interrupted):
            runner.map(pow, [(2, 5)])
        runner.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


@pytest.mark.parametrize(
    "argv",
    [
        ["tune", "{uncertain}"],
        ["sweep", "{rig}", "--vary", "hopper.gap_width=40mm:290mm:3"],
        ["simulate", "{uncertain}", "--truths", "2"],
    ],
    ids=["tune", "sweep", "truths"],
)
@pytest.mark.parametrize("scheduler", [[], ["--scheduler", "tcp://127.0.0.1:9"]], ids=["pool", "dask"])
def test_workers_below_one_is_one_line_for_every_command(capsys, argv, scheduler):
    """One check, make_runner's, for every command that takes --workers; with --scheduler too (where
    the number is not used), before any connection is tried."""
    uncertain = ROOT / "scenarios" / "rig_a_gap160_ramps3s_uncertain.toml"
    paths = {"uncertain": str(uncertain), "rig": str(RIG_A_160)}
    args = [a.format(**paths) for a in argv]
    assert main([*args, "--workers", "0", *scheduler]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err == "pulsectl: error: --workers must be >= 1, got 0\n", err
