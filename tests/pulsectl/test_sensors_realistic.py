"""``[sensors] level_probe`` and ``hopper_load_cells``: what a plant without a level probe, or with a
weighed hopper, reports, and level mode on the point level switches.

Oracles: the mass balance (the hopper's load cells weigh what the plant holds below the
gap), the switch positions (the drive stops where the highest switch trips), and a level
that raises when read (a controller on switches never reads it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import simpy
from numpy.testing import assert_allclose

from plant_model.plant import HopperPlant
from pulsectl.control.controller import PulseController
from pulsectl.errors import ScenarioError
from pulsectl.scenario.adapters import design_scenario, make_controller, plant_config
from pulsectl.scenario.load import apply_overrides, load_scenario, parse_scenario
from pulsectl.simulation.run import simulate

ROOT = Path(__file__).resolve().parents[2]
RIG_A_160 = ROOT / "scenarios" / "rig_a_gap160.toml"
RAMPS = ROOT / "scenarios" / "rig_a_gap160_ramps3s.toml"


def variant(path=RIG_A_160, **overrides):
    base = load_scenario(path)
    return parse_scenario(apply_overrides(base.raw, overrides), source="sensors variant")


def test_defaults_keep_todays_sensors():
    s = load_scenario(RIG_A_160)
    assert s.sensors.level_probe is True and s.sensors.hopper_load_cells is False
    obs = HopperPlant(simpy.Environment(), plant_config(s)).observe()
    assert obs.level_psi == 0.0 and obs.hopper_mass_kg is None


def test_without_a_level_probe_the_observation_carries_no_level():
    s = variant(**{"sensors.level_probe": False, "sensors.level_switches": [0.4]})
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(s))
    plant.command(True)
    env.run(until=15.0)
    obs = plant.observe()
    assert obs.level_psi is None
    assert plant.psi > 0.4 and obs.switches == (True,)  # the switch still sees the fill


def test_the_hopper_load_cells_weigh_the_volume_below_the_gap():
    s = variant(**{"sensors.hopper_load_cells": True})
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(s))
    plant.command(True)
    for t in (5.0, 12.0, 30.0):
        env.run(until=t)
        obs = plant.observe()
        # No noise configured: the reading is the plant's hopper mass, Ψ·ρ_b·V (the mass balance).
        assert_allclose(obs.hopper_mass_kg, plant.hopper_kg, rtol=1e-12)
        assert_allclose(obs.hopper_mass_kg, plant.psi * plant.capacity_kg, rtol=1e-9)
        assert_allclose(obs.mass_kg, plant.silo_kg + plant.hopper_kg, rtol=1e-12)


def test_hopper_load_cells_noise_and_resolution_default_to_the_silo_cells():
    s = variant(
        **{
            "sensors.hopper_load_cells": True,
            "sensors.mass_noise": "0.5 kg",
            "sensors.mass_resolution": "0.1 kg",
        }
    )
    assert (s.sensors.hopper_mass_noise_kg, s.sensors.hopper_mass_resolution_kg) == (0.5, 0.1)
    own = variant(**{"sensors.hopper_load_cells": True, "sensors.hopper_mass_resolution": "0.02 kg"})
    env = simpy.Environment()
    plant = HopperPlant(env, plant_config(own))
    plant.command(True)
    env.run(until=7.3)
    reading = plant.observe().hopper_mass_kg
    steps = reading / 0.02
    assert_allclose(steps, round(steps), atol=1e-9)  # on the 20 g grid
    assert abs(reading - plant.hopper_kg) <= 0.01 + 1e-12  # and within half a step of the truth


def test_hopper_load_cells_draw_their_noise_after_the_other_sensors():
    """Adding the hopper's cells leaves the silo cells' and the probe's noisy readings as they were."""
    noisy = {"sensors.mass_noise": "0.5 kg", "sensors.level_noise": 0.01, "sensors.seed": 3}
    readings = []
    for cells in (False, True):
        env = simpy.Environment()
        plant = HopperPlant(env, plant_config(variant(**noisy, **{"sensors.hopper_load_cells": cells})))
        plant.command(True)
        row = []
        for t in (1.0, 2.0, 3.0):
            env.run(until=t)
            obs = plant.observe()
            row.append((obs.mass_kg, obs.level_psi))
        readings.append(row)
    assert readings[0] == readings[1]


@dataclass(frozen=True)
class _NoLevel:
    """An observation whose level raises when read: a controller on switches must never touch it."""

    switches: tuple[bool, ...]
    drive_state: str = "running"
    drive_fault: int = 0

    @property
    def level_psi(self) -> float:
        raise AssertionError("the controller read level_psi")


def test_level_mode_on_switches_never_reads_the_level():
    c = PulseController("level", frequency_hz=25.0, level_switches=(0.7, 0.3))
    assert c.update(0.0, _NoLevel((False, False))).run
    assert c.update(1.0, _NoLevel((False, True))) is None  # the low switch covered: keep filling
    cmd = c.update(2.0, _NoLevel((True, True)))  # the highest (0.7, listed first) covered: stop
    assert cmd is not None and not cmd.run and "0.7" in c.reason
    assert c.update(3.0, _NoLevel((False, True))) is None  # below the top, above the bottom: idle on
    cmd = c.update(4.0, _NoLevel((False, False)))  # the lowest free: start
    assert cmd is not None and cmd.run and "0.3" in c.reason and c.cycles == 2


def test_level_mode_without_a_probe_runs_on_the_switches_in_the_simulation():
    s = variant(
        RAMPS,
        **{"sensors.level_probe": False, "sensors.level_switches": [0.3, 0.6], "control.mode": "level"},
    )
    assert make_controller(s, design_scenario(s)).level_switches == (0.3, 0.6)
    r = simulate(s, until_s=1800.0)
    tr, events = r.trace, r.events
    commands = [e for e in events if e["event"] == "command"]
    stops = [e["t_s"] for e in commands if not e["run"]]
    starts = [e["t_s"] for e in commands if e["run"]][1:]
    assert len(stops) >= 5 and len(starts) >= 5
    # Each stop comes as Ψ reaches the highest switch, each start as it falls to the lowest.
    assert_allclose(np.interp(stops, tr["t_s"], tr["psi"]), 0.6, atol=1e-9)
    assert_allclose(np.interp(starts, tr["t_s"], tr["psi"]), 0.3, atol=1e-9)
    # The ramp-down overshoots the switch a little; Ψ never goes far past it.
    assert 0.6 < r.summary["max_psi"] < 0.7


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"sensors.level_probe": False, "control.mode": "level"},
            r'\[control\] mode = "level" needs a level measurement: \[sensors\] level_probe = true, or '
            r"level_switches to run on, got level_probe = false and no level_switches$",
        ),
        (
            {
                "sensors.level_probe": False,
                "sensors.level_switches": [0.4],
                "control.mode": "level",
                "control.psi_low": 0.2,
            },
            r"\[control\] psi_low must not be given with \[sensors\] level_probe = false: "
            r".*got psi_low = 0.2$",
        ),
        ({"sensors.level_probe": "no"}, r'\[sensors\] level_probe must be true or false .*got "no"$'),
        (
            {"sensors.hopper_mass_noise": "1 kg"},
            r"\[sensors\] hopper_mass_noise must not be given without hopper_load_cells = true",
        ),
    ],
)
def test_sensor_rules_are_one_line_errors(overrides, message):
    with pytest.raises(ScenarioError, match=message) as info:
        variant(**overrides)
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------- on CAN


def _frames_of(log, name):
    from pulsectl.canbus.codec import MessageCodec

    codec = MessageCodec()
    fid = codec.message(name).frame_id
    return [
        (m.timestamp, codec.decode_unchecked(fid, m.data).signals) for m in log if m.arbitration_id == fid
    ]


def _can_run(scenario, until_s):
    from pulsectl.canbus.loop import CanLoop
    from pulsectl.canbus.simbus import simulated_bus_pair
    from pulsectl.simulation.run import Simulation

    log = []
    with simulated_bus_pair() as buses:
        loop = CanLoop(buses, on_frame=log.append)
        sim = Simulation(scenario, until_s=until_s, loop=loop)
        result = sim.run()
    return loop, result, log


def test_not_available_is_the_one_out_of_range_level_the_codec_accepts():
    from pulsectl.canbus.codec import CodecError, MessageCodec

    tx, rx = MessageCodec(), MessageCodec()
    na = tx.named_value("HopperSensors", "HS_Level", "not_available")
    step = tx.signal("HopperSensors", "HS_Level").scale
    assert na > tx.signal("HopperSensors", "HS_Level").maximum  # outside the range [0, 1]
    fid, data = tx.encode("HopperSensors", HS_LevelSwitches=0, HS_LoadCellMass=1.0, HS_Level=na)
    assert data[-2:] == b"\xff\xff"  # raw 0xFFFF, as the DBC's value table names it
    assert rx.receive(fid, data, timestamp=0.0).signals["HS_Level"] == na
    with pytest.raises(CodecError, match="HS_Level must be in"):
        tx.encode("HopperSensors", HS_LevelSwitches=0, HS_LoadCellMass=1.0, HS_Level=na - step)
    # A frame with another raw value above the range is rejected and counted, CRC and counter valid.
    from pulsectl.canbus.e2e import protect

    layout = tx.layout("HopperSensors")
    payload = bytearray(layout.pack({"HS_LevelSwitches": 0, "HS_LoadCellMass": 1.0, "HS_Level": 0.5}))
    payload[-2:] = (0xFFFE).to_bytes(2, "little")
    bad = protect(fid, bytes(payload), 1)
    verdict = rx.receive(fid, bad, timestamp=0.1)
    assert verdict.reason == "out_of_range" and rx.rejected["out_of_range"] == 1


def test_level_mode_on_switches_over_can_never_sees_a_level_and_decides_as_in_process():
    s = variant(
        RAMPS,
        **{"sensors.level_probe": False, "sensors.level_switches": [0.3, 0.6], "control.mode": "level"},
    )
    loop, result, log = _can_run(s, 600.0)
    sensors = _frames_of(log, "HopperSensors")
    assert sensors and all(sig["HS_Level"] > 1.0 for _, sig in sensors)  # every frame: not_available
    assert loop.controller_node.observation().level_psi is None
    assert sum(loop.controller_node.codec.rejected.values()) == 0
    # The decisions of the switches, each within the bus latency of its switch's crossing in this
    # run's plant: the crossing is seen on the next HopperSensors frame (a sensor cycle, sent 1 ms
    # into it) and acted on at the controller's next command tick; the level is never needed.
    codec = loop.controller_node.codec
    latency = codec.cycle_time_s("HopperSensors") + 0.001 + codec.cycle_time_s("DriveCommand")
    crossings = {(e["psi"], e["rising"]): [] for e in result.events if e["event"] == "level"}
    for e in result.events:
        if e["event"] == "level":
            crossings[(e["psi"], e["rising"])].append(e["t_s"])
    decisions = loop.controller_node.decisions[1:]  # the first is the start at t = 0
    assert len(decisions) >= 8
    for t, run in decisions:
        times = np.array(crossings[(0.3, False)] if run else crossings[(0.6, True)])
        latest = times[times <= t].max()
        assert 0.0 <= t - latest <= latency + 1e-9, (t, run, latest)
    # As many cycles as in-process, give or take the one the start sequences' delays cost.
    assert abs(result.summary["cycles"] - simulate(s, until_s=600.0).summary["cycles"]) <= 1


def test_the_weighed_hopper_goes_over_can_and_reaches_the_controller():
    s = variant(**{"sensors.hopper_load_cells": True})
    loop, result, log = _can_run(s, 30.0)
    weights = _frames_of(log, "HopperWeight")
    assert len(weights) == pytest.approx(30.0 / 0.1, abs=1)
    # Each frame carries the plant's hopper mass at its send time, to the DBC's 0.01 kg.
    t = np.array([ts for ts, _ in weights])
    sent = np.array([sig["HW_Mass"] for _, sig in weights])
    true = np.interp(t, result.trace["t_s"], result.trace["hopper_mass_kg"])
    assert_allclose(sent, true, atol=0.005 + 1e-9)
    assert sent.max() > 10.0  # the volume fills in the run
    obs = loop.controller_node.observation()
    assert obs.hopper_mass_kg == pytest.approx(sent[-1])


def test_a_plant_without_hopper_load_cells_sends_no_hopper_weight():
    loop, _, log = _can_run(load_scenario(RIG_A_160), 5.0)
    assert not _frames_of(log, "HopperWeight")
    assert loop.controller_node.observation().hopper_mass_kg is None
    assert loop.controller_node.observation().level_psi is not None


@pytest.mark.parametrize("probe", [True, False])
def test_the_cia402_drive_maps_no_level_probe_to_0xffff(probe):
    from pulsectl.canbus.bus import virtual_bus_pair
    from pulsectl.canbus.canopen.drive import LEVEL_NOT_AVAILABLE, Cia402Drive

    s = variant(**{"sensors.level_probe": probe})
    with virtual_bus_pair() as (bus, _):
        env = simpy.Environment()
        plant = HopperPlant(env, plant_config(s), record=False)
        drive = Cia402Drive(env, plant, bus, 5)
        try:
            plant.command(True)
            env.run(until=10.0)
            drive._publish_plant(plant.observe())
            level = drive.node.sdo[0x2101].raw
        finally:
            drive.close()
    # 0x2101 is Ψ × 10000 (the EDS); 0xFFFF, above any Ψ, where there is no probe.
    assert level == (round(plant.psi * 10000) if probe else LEVEL_NOT_AVAILABLE)
    assert LEVEL_NOT_AVAILABLE > 10000
