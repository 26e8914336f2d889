"""Fixtures of the pulsectl tests: the reference scenario, pairs of ``virtual`` CAN buses, a Ctrl-C
inside a plant run."""

from __future__ import annotations

from pathlib import Path

import pytest
import simpy

from pulsectl.canbus.bus import virtual_bus_pair
from pulsectl.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def rig_a_160():
    return load_scenario(ROOT / "scenarios" / "rig_a_gap160.toml")


@pytest.fixture
def virtual_pair():
    """Two ends of one in-process ``virtual`` channel, unique to the test, shut down after it.

    The package's own :func:`~pulsectl.canbus.bus.virtual_bus_pair` (``ignore_config=True``: a
    developer's ~/.canrc must not redirect the test).
    """
    with virtual_bus_pair() as pair:
        yield pair


@pytest.fixture
def ctrl_c_at_plant_step(monkeypatch):
    """``arm(n)``: the n-th SimPy event from then on (of any plant run) raises KeyboardInterrupt, once,
    as a Ctrl-C between two events would; returns the list whose item 0 counts the events taken."""
    real = simpy.Environment.step

    def arm(step: int) -> list[int]:
        taken = [0]

        def step_or_ctrl_c(env):
            taken[0] += 1
            if taken[0] == step:
                raise KeyboardInterrupt
            return real(env)

        monkeypatch.setattr(simpy.Environment, "step", step_or_ctrl_c)
        return taken

    return arm
