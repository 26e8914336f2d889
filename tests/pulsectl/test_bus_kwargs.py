"""``--bus-kwargs KEY=VALUE ...`` of ``pulsectl plant`` and ``controller``: each item checked.

Oracles: the rule each bad item breaks, from the item itself; a good item's value seen in what
the bus does (python-can's ``virtual`` bus gives a frame back to its sender only where it was
opened with ``receive_own_messages`` true).
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from pulsectl.canbus.bus import open_bus
from pulsectl.cli import EXIT_ERROR, build_parser, main

RIG_A = str(Path(__file__).resolve().parents[2] / "scenarios" / "rig_a_gap160.toml")


@pytest.mark.parametrize("node", ["plant", "controller"])
@pytest.mark.parametrize(
    ("items", "bad", "rule"),
    [
        (["app_name"], "app_name", "has no '='"),
        (["=1"], "=1", "has an empty key"),
        (["serial="], "serial=", "has an empty value"),
        (["serial= "], "serial= ", "has an empty value"),
        (["app-name=x"], "app-name=x", "is not a Python name"),
        (["serial=1", "serial=2"], "serial=2", "repeats the key serial (given before as serial=1)"),
        (["serial=1", "--bus-kwargs", "serial=1"], "serial=1", "repeats the key serial"),
    ],
)
def test_a_bad_item_is_one_line_naming_the_option_the_item_and_the_rule(capsys, node, items, bad, rule):
    status = main([node, RIG_A, "--duration", "1 s", "--bus-kwargs", *items])
    captured = capsys.readouterr()
    assert status == EXIT_ERROR and captured.out == ""
    assert captured.err.count("\n") == 1, captured.err
    assert captured.err.startswith(f"pulsectl: error: --bus-kwargs item {bad!r} "), captured.err
    assert rule in captured.err


@pytest.mark.parametrize(("value", "echoed"), [("true", True), ("false", False)])
def test_good_items_reach_the_bus_with_python_cans_values_and_repeated_options_add_up(value, echoed):
    args = build_parser().parse_args(
        ["plant", RIG_A, "--bus-kwargs", f"receive_own_messages={value}", "--bus-kwargs", "spare=0x10"]
    )
    assert args.bus_kwargs == {"receive_own_messages": echoed, "spare": "0x10"}
    bus = open_bus(args)
    try:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        back = bus.recv(timeout=0.0)
    finally:
        bus.shutdown()
    assert (back is not None and back.arbitration_id == 0x123) is echoed
