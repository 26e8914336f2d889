"""The lateness meter both kinds of real-time node share (the DBC nodes and the CiA 402 drive)."""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace

from pulsectl.canbus.nodes import Lateness


def env_at(now_s: float, synced_ago_s: float) -> SimpleNamespace:
    """What a RealtimeEnvironment exposes: env time ``now_s``, synced ``synced_ago_s`` of wall time ago."""
    return SimpleNamespace(now=now_s, real_start=time.monotonic() - synced_ago_s, env_start=0.0, factor=1.0)


def test_a_tick_behind_the_wall_clock_counts_late_and_is_logged_once_per_10_s(caplog):
    # env time 1 s, but 3 s of wall time since the sync: at least 2 s behind.
    env = env_at(1.0, 3.0)
    meter = Lateness(env, "plant", threshold_s=0.005)
    with caplog.at_level(logging.WARNING, logger="pulsectl.canbus.nodes"):
        meter.check()
        meter.check()
    assert meter.late_ticks == 2
    assert meter.max_s >= 2.0
    warnings = [r for r in caplog.records if "falling behind real time" in r.getMessage()]
    assert len(warnings) == 1 and warnings[0].getMessage().startswith("plant is falling behind")


def test_a_tick_ahead_of_the_wall_clock_is_not_late():
    env = env_at(10.0, 1.0)  # env time 10 s after 1 s of wall time: early, lag negative
    meter = Lateness(env, "controller", threshold_s=0.005)
    meter.check()
    assert meter.late_ticks == 0 and meter.max_s == 0.0
