"""Issue 19 as processes over python-can-remote: a lying level switch (19.4), one forged EMCY and
one forged heartbeat on the CiA 402 bus (19.5).

Built as tests/integration/test_two_processes.py's process tests are (its helpers): each node a
``python -m pulsectl`` process on a python-can-remote server's virtual channel, the test a third
bus end. Functions are asserted, with timeouts roomy for a loaded machine; no wall-clock
performance is asserted.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time

import can
import pytest
from integration.test_two_processes import (
    ADAPTIVE_SCALED,
    DRIVE_COMMAND,
    DRIVE_NODE,
    DRIVE_STATUS,
    EMCY_DRIVE,
    EXIT_FAULT_STOP,
    HEARTBEAT_DRIVE,
    HOPPER_SENSORS,
    PLANT_POLL_S,
    ROOT,
    RPDO1,
    STARTUP_BUDGET_S,
    T_CMD_S,
    TIMING,
    TPDO1,
    Cia402Pair,
    NodeRun,
    cia402_long_run,
    node_env,
    operation_enabled_at_speed,
    read_blf,
    signals_of,
    tail,
    wait_for_first,
)

pytestmark = pytest.mark.slow


# -- 19.4: the adaptive controller against a plant whose level switch is stuck off ---------------


def test_an_adaptive_controller_against_a_plant_with_its_switch_stuck_off_alarms_and_stops(
    spawn, remote_server, tmp_path
):
    """``pulsectl controller`` (adaptive) against ``pulsectl plant --fault level_switch:stuck_off``
    (from the start) over python-can-remote: the switch never rises, the controller names it
    (``level_switch_implausible``, "not risen"), commands stop for good and ends in a safe stop
    (exit 3), and the plant's drive is at rest from then on.

    Bound of the alarm, as in simulated time (tests/pulsectl/test_fault_detection.py): the
    controller's own ``switch_deadline_s`` after its first run command (a fill from empty to the
    switch at the model's +2σ, plus the ramp-up and the slack), then its next load-cell sample,
    plus the real-time latency (its DriveCommand tick, each node's measured lateness, a late tick).
    Then the drive takes its ramp-down after the stop command reaches it.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    from pulsectl.files import dumps_toml
    from pulsectl.scenario.adapters import design_scenario, make_controller
    from pulsectl.scenario.load import apply_overrides, load_scenario

    raw = load_scenario(ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml").raw
    overrides = {
        **ADAPTIVE_SCALED,
        "can.command_timeout": f"{TIMING.command_timeout_s} s",
        "can.status_timeout": f"{TIMING.status_timeout_s} s",
        "can.sensor_timeout": f"{TIMING.sensor_timeout_s} s",
    }
    path = tmp_path / "adaptive_scaled.toml"
    path.write_text(dumps_toml(apply_overrides(raw, overrides)), encoding="utf-8")
    scenario = load_scenario(path)
    nominal_controller = make_controller(scenario, design_scenario(scenario))
    deadline_s = nominal_controller.switch_deadline_s
    sample_s = nominal_controller.settings.sample_period_s
    ramp_down_s = scenario.drive.ramp_down_s
    controller_s = deadline_s + 10.0

    files = {
        n: {k: tmp_path / f"{n}.{k}" for k in ("blf", "json", "stderr")} for n in ("plant", "controller")
    }

    def start(name: str, duration_s: float, extra: list[str]) -> subprocess.Popen:
        argv = [
            sys.executable,
            "-m",
            "pulsectl",
            name,
            str(path),
            "-i",
            "remote",
            "-c",
            remote_server,
            *extra,
        ]
        argv += ["--duration", f"{duration_s} s", "--json", "--can-log", str(files[name]["blf"])]
        with files[name]["json"].open("wb") as out, files[name]["stderr"].open("wb") as err:
            return spawn(argv, stdout=out, stderr=err, env=node_env())

    plant_proc = start("plant", 300.0, ["--fault", "level_switch:stuck_off"])
    bus = can.Bus(interface="remote", channel=remote_server, ignore_config=True)
    try:
        wait_for_first(
            bus, DRIVE_STATUS, plant_proc, files["plant"]["stderr"], max(30.0, 5 * STARTUP_BUDGET_S)
        )
    finally:
        bus.shutdown()
    controller_proc = start("controller", controller_s, [])
    budget_s = 5 * STARTUP_BUDGET_S + controller_s + 60.0
    try:
        code = controller_proc.wait(timeout=budget_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"pulsectl controller did not end within {budget_s:.0f} s")
    time.sleep(max(ramp_down_s, 0.5) + 1.0)  # the plant's drive ramps down and reports it
    plant_proc.terminate()
    assert plant_proc.wait(timeout=60.0) == 130, tail(files["plant"]["stderr"].read_text())
    runs = {}
    for name in ("plant", "controller"):
        f = files[name]
        runs[name] = NodeRun(
            0, json.loads(f["json"].read_text()), f["stderr"].read_text(), read_blf(f["blf"]), 0.0
        )
    plant, controller = runs["plant"], runs["controller"]
    ps, cs = plant.stats, controller.stats

    # Not vacuous: the plant's switch said "off" in every HopperSensors frame while the volume filled.
    sensors = [sig for _, sig in signals_of(plant.of(HOPPER_SENSORS))]
    assert sensors and {sig["HS_LevelSwitches"] for sig in sensors} == {0}
    assert ps["max_psi"] > 0.4, ps["max_psi"]  # the switch's level was passed: it lied

    assert cs["alarm"] == "level_switch_implausible", cs["reason"]
    assert "level switch implausible" in cs["reason"] and "not risen" in cs["reason"], cs["reason"]
    assert code == EXIT_FAULT_STOP, tail(controller.stderr)
    decisions = cs["decisions"]
    assert decisions[0]["run"] and not decisions[-1]["run"], decisions
    assert [d["run"] for d in decisions] == [True, False], decisions  # one run, then stop for good
    latency = T_CMD_S + PLANT_POLL_S + TIMING.tick_late_s + ps["max_lateness_s"] + cs["max_lateness_s"]
    took = decisions[1]["t_s"] - decisions[0]["t_s"]
    assert deadline_s - latency <= took <= deadline_s + sample_s + latency, (took, deadline_s, latency)
    # Every DriveCommand the controller sent after its stop says stop, to its end.
    commands = signals_of(controller.of(DRIVE_COMMAND))
    t_stop_wall = controller.of(DRIVE_COMMAND)[0].t + decisions[1]["t_s"] - decisions[0]["t_s"]
    after = [sig for t, sig in commands if t > t_stop_wall + T_CMD_S + latency]
    assert after and {sig["DC_RunRequest"] for sig in after} == {0}
    # The drive: at rest within its ramp-down after the stop reached it, and at rest at the end.
    status = signals_of(plant.of(DRIVE_STATUS))
    later = [
        sig["DS_ActualFrequency"] for t, sig in status if t > t_stop_wall + ramp_down_s + 2 * latency + 0.1
    ]
    assert later and set(later) == {0.0}, sorted(set(later))[:5]
    print(
        f"switch stuck off as processes: alarm {took:.2f} s after the run (deadline {deadline_s:.2f} s, "
        f"sample {sample_s} s, latency {latency:.3f} s); peak Ψ {ps['max_psi']:.3f}; {cs['reason']}"
    )


# -- 19.5: one forged EMCY, one forged heartbeat (the CiA 402 drive and its master) ------------------

NMT_LEFT_ERROR = 0x8100
RUN_RPM = 1500
#: How long the master runs in the forged-frame test: its boot, the drive at speed, two forged
#: frames a second apart each, the real fault, and seconds after it.
FORGED_CONTROLLER_S = 14.0


def rpdo1_of(run: NodeRun) -> list[tuple[float, int, int]]:
    return [(f.t, *struct.unpack("<Hh", f.data)) for f in run.of(RPDO1)]


def tpdo1_of(run: NodeRun) -> list[tuple[float, int, int]]:
    return [(f.t, *struct.unpack_from("<Hh", f.data)) for f in run.of(TPDO1) if len(f.data) == 6]


def test_one_forged_emcy_or_heartbeat_does_not_stop_the_master_and_a_real_fault_still_does(
    spawn, remote_server, short_schedule, tmp_path
):
    """Issue 19.5 as processes: while the CiA 402 drive runs under its master, a third node sends one
    EMCY with the drive's COB-ID (0x085, error 0x2310 "current") and, a second later, one heartbeat
    with the drive's COB-ID (0x705) saying pre-operational. CANopen has no authentication, so either
    one frame stopped the master (denial of service by one frame). Now: the drive's next TPDO1 shows
    no fault nor warning, and its next heartbeat says operational, so the master drops both and goes
    on commanding 1500 rpm, and the drive runs on. Then a real fault (NMT "enter pre-operational" to
    the drive, test_two_processes.py's case 19.1: the drive's 0x6007 reaction, EMCY 0x8100) still
    stops the master, exit 3.
    """
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    pair = Cia402Pair(spawn, remote_server, cia402_long_run(short_schedule), tmp_path, FORGED_CONTROLLER_S)
    t_running = pair.wait_tpdo1(operation_enabled_at_speed, "operation enabled at 1500 rpm")
    t_emcy = time.time()
    pair.bus.send(
        can.Message(arbitration_id=EMCY_DRIVE, data=struct.pack("<HB5x", 0x2310, 0x03), is_extended_id=False)
    )
    time.sleep(1.0)
    t_heartbeat = time.time()
    pair.bus.send(can.Message(arbitration_id=HEARTBEAT_DRIVE, data=[0x7F], is_extended_id=False))
    time.sleep(1.0)
    t_still = pair.wait_tpdo1(operation_enabled_at_speed, "the drive still at speed after the forged frames")
    alive = pair.controller.poll() is None
    t_nmt = time.time()
    pair.bus.send(can.Message(arbitration_id=0x000, data=[0x80, DRIVE_NODE], is_extended_id=False))
    code, plant, controller = pair.finish()
    ps, cs = plant.stats, controller.stats
    assert alive, "the master ended before the real fault: the forged frames stopped it"
    assert t_running < t_emcy < t_heartbeat < t_still < t_nmt
    # The master saw the forged EMCY (its log holds it) and did not stop on it, nor on the heartbeat.
    assert [e["code"] for e in cs["emcy"]][:1] == [0x2310], cs["emcy"]
    assert any(f.id == HEARTBEAT_DRIVE and bytes(f.data) == b"\x7f" for f in controller.frames)
    window = [(t, cw, rpm) for t, cw, rpm in rpdo1_of(controller) if t_emcy < t < t_nmt]
    assert len(window) >= 20 and {rpm for _, _, rpm in window} == {RUN_RPM}, sorted(
        {rpm for *_, rpm in window}
    )
    drive = [(t, sw, rpm) for t, sw, rpm in tpdo1_of(plant) if t_emcy + 0.2 < t < t_nmt]
    assert drive and all(operation_enabled_at_speed(sw, rpm) for _, sw, rpm in drive)
    # The real fault: the drive's own EMCY 0x8100 and its 0x6007 reaction; the master's safe stop.
    assert [d["code"] for d in ps["drive_faults"]] == [NMT_LEFT_ERROR], ps["drive_faults"]
    assert [e["code"] for e in cs["emcy"]] == [0x2310, NMT_LEFT_ERROR], cs["emcy"]
    assert cs["stop_reason_name"] in ("drive_fault", "drive_silent"), cs["reason"]
    assert code == EXIT_FAULT_STOP, tail(controller.stderr)
    print(f"forged EMCY and heartbeat dropped; the real fault stopped the master: {cs['reason']}")
