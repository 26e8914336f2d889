"""The shipped EDS, read by canopen's own importer, against the objects CiA 301 and CiA 402 prescribe.

The expected table is written from the profiles (CiA 301 communication objects, CiA 402 vl mode
objects) and issue 13, not from the EDS: index, data type, access and the default a PLC relies on.
"""

from __future__ import annotations

import re
import subprocess
import sys

import canopen
import pytest
from canopen.objectdictionary import datatypes as dt

from pulsectl.canbus.canopen import eds_path, eds_text

NODE_ID = 5

#: (index, subindex) -> (data type, access, default or None when any value will do).
#: Access "rw*" accepts rw, rww and rwr (the PDO direction hint of CiA 306).
EXPECTED = {
    (0x1000, 0): (dt.UNSIGNED32, "ro", 0x00010192),  # frequency converter: type 0x01, profile 402
    (0x1001, 0): (dt.UNSIGNED8, "ro", 0),
    (0x1003, 0): (dt.UNSIGNED8, "rw", 0),  # writing 0 clears the error history (CiA 301)
    (0x1003, 1): (dt.UNSIGNED32, "ro", 0),
    (0x1016, 1): (dt.UNSIGNED32, "rw", 0),  # consumer heartbeat off until the master configures it
    (0x1017, 0): (dt.UNSIGNED16, "rw", None),
    (0x1018, 0): (dt.UNSIGNED8, "ro", None),
    (0x1018, 1): (dt.UNSIGNED32, "ro", None),
    (0x1400, 1): (dt.UNSIGNED32, "rw", 0x200 + NODE_ID),  # pre-defined connection set: RPDO1
    (0x1400, 2): (dt.UNSIGNED8, "rw", 255),
    (0x1800, 1): (dt.UNSIGNED32, "rw", 0x180 + NODE_ID),  # TPDO1
    (0x1800, 2): (dt.UNSIGNED8, "rw", 255),
    (0x1801, 1): (dt.UNSIGNED32, "rw", 0x280 + NODE_ID),  # TPDO2: the hopper sensors
    (0x1600, 0): (dt.UNSIGNED8, "rw", None),
    (0x1A00, 0): (dt.UNSIGNED8, "rw", None),
    (0x1A01, 0): (dt.UNSIGNED8, "rw", None),
    (0x6007, 0): (dt.INTEGER16, "rw", 1),  # abort connection option: 1 = fault signal
    (0x603F, 0): (dt.UNSIGNED16, "ro", 0),
    (0x6040, 0): (dt.UNSIGNED16, "rw*", 0),
    (0x6041, 0): (dt.UNSIGNED16, "ro", None),
    (0x605A, 0): (dt.INTEGER16, "rw", None),
    (0x6060, 0): (dt.INTEGER8, "rw", 2),  # velocity mode (vl)
    (0x6061, 0): (dt.INTEGER8, "ro", 2),
    (0x6042, 0): (dt.INTEGER16, "rw*", 0),
    (0x6043, 0): (dt.INTEGER16, "ro", None),
    (0x6044, 0): (dt.INTEGER16, "ro", None),
    (0x6046, 1): (dt.UNSIGNED32, "rw", None),
    (0x6046, 2): (dt.UNSIGNED32, "rw", None),
    (0x6048, 1): (dt.UNSIGNED32, "rw", None),
    (0x6048, 2): (dt.UNSIGNED16, "rw", None),
    (0x6049, 1): (dt.UNSIGNED32, "rw", None),
    (0x6049, 2): (dt.UNSIGNED16, "rw", None),
    (0x604A, 1): (dt.UNSIGNED32, "rw", None),  # vl velocity quick stop: delta speed
    (0x604A, 2): (dt.UNSIGNED16, "rw", None),  # and delta time
}
#: Objects the profile lets a master map into PDOs, in the direction it needs them.
RPDO_MAPPABLE = {0x6040, 0x6042}
TPDO_MAPPABLE = {0x6041, 0x6043, 0x6044, 0x603F}


@pytest.fixture(scope="module")
def od():
    return canopen.objectdictionary.import_od(eds_path(), node_id=NODE_ID)


def entry(od, index, sub):
    obj = od[index]
    return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]


@pytest.mark.parametrize(("index", "sub"), sorted(EXPECTED), ids=lambda x: f"{x:04X}" if x > 255 else str(x))
def test_every_listed_object_has_its_type_access_and_default(od, index, sub):
    data_type, access, default = EXPECTED[(index, sub)]
    var = entry(od, index, sub)
    assert var.data_type == data_type
    if access == "rw*":
        assert var.access_type in ("rw", "rww", "rwr")
    else:
        assert var.access_type == access
    if default is not None:
        assert var.default == default


def test_pdo_mappable_objects_are_marked_so(od):
    for index in RPDO_MAPPABLE | TPDO_MAPPABLE:
        assert od[index].pdo_mappable, hex(index)


def mapped(od, mapping_index):
    rec = od[mapping_index]
    return [rec[s].default for s in range(1, rec[0].default + 1)]


@pytest.mark.parametrize("mapping_index", [0x1600, 0x1A00, 0x1A01])
def test_default_mappings_map_existing_mappable_objects_within_8_bytes(od, mapping_index):
    entries = mapped(od, mapping_index)
    assert entries
    bits = 0
    for e in entries:
        index, sub, length = e >> 16, (e >> 8) & 0xFF, e & 0xFF
        var = entry(od, index, sub)
        assert var.pdo_mappable, hex(e)
        assert len(var) == length, hex(e)  # the mapped length is the object's size in bits
        bits += length
    assert bits <= 64


def test_the_rpdo_carries_controlword_and_target_velocity_and_the_tpdo_the_answers(od):
    rpdo = {e >> 16 for e in mapped(od, 0x1600)}
    tpdo = {e >> 16 for e in mapped(od, 0x1A00)}
    assert rpdo == {0x6040, 0x6042}
    assert {0x6041, 0x6044} <= tpdo
    assert all(not od[i].writable for i in tpdo)  # what the drive sends, the master only reads


def test_sensor_tpdo_maps_mass_level_and_switches_of_the_manufacturer_area(od):
    for e in mapped(od, 0x1A01):
        assert 0x2000 <= e >> 16 < 0x6000
    names = " ".join(od[e >> 16].name.lower() for e in mapped(od, 0x1A01))
    for word in ("mass", "level", "switches"):
        assert word in names


def test_pulsectl_eds_prints_the_shipped_file(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pulsectl", "eds"], capture_output=True, text=True, timeout=60, check=True
    )
    assert done.stdout == eds_text()
    copy = tmp_path / "drive.eds"
    copy.write_text(done.stdout, encoding="utf-8")
    assert canopen.objectdictionary.import_od(str(copy), node_id=1)[0x1000].default == 0x00010192


def test_an_independent_eds_checker_finds_nothing_to_fix(tmp_path):
    """eds-utils (an EDS editor's reader) parses the file its own way and lists what it would fix."""
    # A test dependency (pyproject's [test]): missing is a failure, not a skip.
    from eds_utils.core.file_io.read_eds import read_eds

    _, errors = read_eds(eds_path())
    assert errors == []
    # The checker is not blind: a mapping of the wrong length is reported.
    broken = tmp_path / "broken.eds"
    text = eds_text().replace("DefaultValue=0x60400010", "DefaultValue=0x60400020")
    broken.write_text(text, encoding="utf-8")
    _, errors = read_eds(str(broken))
    assert any("wrong mapped object size" in e for e in errors), errors


def test_the_default_mappings_documented_at_the_top_of_the_eds_are_the_eds_own(od):
    """The comment a PLC engineer reads first (``pulsectl eds | head``) names each PDO's objects,
    in order, its COB-ID and its period: the same as the objects below it."""
    documented = {
        m["pdo"]: m
        for m in re.finditer(
            r"^;\s+(?P<pdo>[RT]PDO\d) 0x(?P<base>[0-9A-F]{3})\+node: (?P<objects>.*?)"
            r"(?:; every (?P<ms>\d+) ms)?$",
            eds_text(),
            flags=re.MULTILINE,
        )
    }
    channels = {"RPDO1": (0x1400, 0x1600), "TPDO1": (0x1800, 0x1A00), "TPDO2": (0x1801, 0x1A01)}
    assert set(documented) == set(channels)
    for pdo, (comm, mapping) in channels.items():
        doc = documented[pdo]
        assert [int(i, 16) for i in re.findall(r"0x([0-9A-F]{4})", doc["objects"])] == [
            e >> 16 for e in mapped(od, mapping)
        ], pdo
        assert od[comm][1].default == int(doc["base"], 16) + NODE_ID, pdo
        if doc["ms"] is not None:
            assert od[comm][5].default == int(doc["ms"]), pdo


def test_the_eds_states_the_limits_that_bound_every_stop(od):
    """Issue 19: what a converter protects has a limit a PLC can read from the EDS.

    Invariants, not the values: the max amount limits (it lies below what 0x6042, INTEGER16, can ask,
    and above 0, the minimum amount's range within it); each deceleration has a positive minimum rate
    (delta speed at least its LowLimit per delta time at most its HighLimit), so a stop from the max
    amount ends within a time the EDS gives; the quick stop is at least as fast as the slowest normal
    stop; 0x6007 excludes 0 (no action).
    """
    max_amount = od[0x6046][2]
    assert max_amount.max is not None and 0 < max_amount.max < 2**15 - 1
    assert od[0x6046][1].max is not None and od[0x6046][1].max <= max_amount.max
    rates = {}
    for index in (0x6049, 0x604A):
        speed, delta_t = od[index][1], od[index][2]
        assert speed.min is not None and speed.min > 0 and delta_t.max is not None and delta_t.max > 0
        rates[index] = speed.min / delta_t.max  # rpm per s, the slowest the drive accepts
        assert max_amount.max / rates[index] < 3600.0  # a stop from the max amount ends within an hour
    assert rates[0x604A] >= rates[0x6049]
    assert od[0x6007].min >= 1 and od[0x6007].max == 3
