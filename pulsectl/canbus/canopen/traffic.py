"""CANopen traffic decoded with the shipped EDS (``pulsectl decode LOG --profile cia402 --node-id N``).

Each frame of a log is read as the pre-defined connection set of CiA 301 gives it: NMT commands,
heartbeats (boot-up and NMT state) of any node, and, of the drive ``node_id``, its SDO requests and
answers (object named from the EDS, expedited value decoded with its data type, abort code with
its meaning), its PDOs unpacked with the EDS's default mapping (canopen's own ``PdoMap``), and its
EMCY frames (error code, register, meaning). The statusword and the controlword are named by their
CiA 402 state and command. A frame that is not what the EDS says is a verdict, not a crash:
``wrong_length`` (a PDO, heartbeat, SDO or EMCY of the wrong size), ``wrong_format`` (29-bit, CAN FD,
remote or error frame) or ``unknown_id`` (no object of the connection set of this drive).

A record has the keys of the DBC decoding (``t_s``, ``id``, ``message``, ``signals``, ``units``,
``labels``, ``e2e``, ``data``), ``e2e`` being the verdict here (CANopen frames carry no CRC of their own).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from canopen.sdo.exceptions import SdoAbortedError

from pulsectl.canbus.canopen import eds_path
from pulsectl.canbus.canopen.master import NMT_STATES, state_of
from pulsectl.canbus.canopen.network import function_of, node_of
from pulsectl.canbus.canopen.state_machine import command_of

#: Verdicts of the CANopen decoding, besides "ok".
VERDICTS = ("wrong_length", "wrong_format", "unknown_id")
NMT_COMMANDS = {
    0x01: "start",
    0x02: "stop",
    0x80: "enter pre-operational",
    0x81: "reset node",
    0x82: "reset communication",
}
#: SDO command specifiers (bits 5-7) of a request (client to server) and of an answer.
SDO_REQUESTS = {1: "download", 2: "upload", 4: "abort"}
SDO_ANSWERS = {2: "upload answer", 3: "download answer", 4: "abort"}


def _name(text: str) -> str:
    return text.replace(" ", "_")


def _title(obj: Any) -> str:
    """An object's name as the EDS gives it, with its record's for a subindex."""
    if obj is None:
        return "not in the EDS"
    parent = getattr(obj, "parent", None)
    if isinstance(parent, canopen.objectdictionary.ODRecord | canopen.objectdictionary.ODArray):
        return f"{parent.name}: {obj.name}"
    return obj.name


class Cia402Traffic:
    """Decodes the frames of a CANopen bus with the EDS of drive ``node_id``."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.od = canopen.objectdictionary.import_od(eds_path(), node_id)
        self.network = canopen.Network()  # no bus: the PDO maps only need somewhere to subscribe
        self.node = canopen.RemoteNode(node_id, self.od)
        self.network.add_node(self.node)
        self.pdos: dict[int, tuple[str, Any]] = {}
        for kind, maps in (("TPDO", self.node.tpdo), ("RPDO", self.node.rpdo)):
            maps.read(from_od=True)
            for number, pdo_map in maps.map.items():
                if pdo_map.enabled and pdo_map.map:
                    self.pdos[pdo_map.cob_id] = (f"{kind}{number}", pdo_map)

    def _object(self, index: int, subindex: int) -> Any:
        try:
            obj = self.od[index]
        except KeyError:
            return None
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            return obj if subindex == 0 else None
        try:
            return obj[subindex]
        except KeyError:
            return None

    def decode(self, frame: can.Message) -> dict[str, Any]:
        data = bytes(frame.data)
        record: dict[str, Any] = {
            "t_s": float(frame.timestamp),
            "id": frame.arbitration_id,
            "message": None,
            "signals": {},
            "units": {},
            "labels": {},
            "e2e": "ok",
            "data": data.hex(),
        }
        if frame.is_extended_id or frame.is_fd or frame.is_remote_frame or frame.is_error_frame:
            record["e2e"] = "wrong_format"
            return record
        can_id, kind = frame.arbitration_id, function_of(frame.arbitration_id)
        if can_id == 0:
            return self._nmt(record, data)
        if kind == "heartbeat":
            return self._heartbeat(record, data, node_of(can_id))
        if node_of(can_id) != self.node_id:
            record["e2e"] = "unknown_id"
            return record
        if can_id in self.pdos:
            return self._pdo(record, data, *self.pdos[can_id])
        if kind == "emcy":
            return self._emcy(record, data)
        if kind in ("sdo_rx", "sdo_tx"):
            return self._sdo(record, data, request=kind == "sdo_rx")
        record["e2e"] = "unknown_id"
        return record

    def _nmt(self, record: dict[str, Any], data: bytes) -> dict[str, Any]:
        record["message"] = "NMT"
        if len(data) != 2:
            record["e2e"] = "wrong_length"
            return record
        record["signals"] = {"command": data[0], "node": data[1]}
        record["labels"] = {
            "command": NMT_COMMANDS.get(data[0], "unknown"),
            **({"node": "all"} if data[1] == 0 else {}),
        }
        return record

    def _heartbeat(self, record: dict[str, Any], data: bytes, node: int) -> dict[str, Any]:
        record["message"] = f"Heartbeat_{node}"
        if len(data) != 1:
            record["e2e"] = "wrong_length"
            return record
        state = data[0] & 0x7F
        record["signals"] = {"state": state}
        record["labels"] = {"state": "boot-up" if state == 0 else NMT_STATES.get(state, "unknown").lower()}
        return record

    def _pdo(self, record: dict[str, Any], data: bytes, name: str, pdo_map: Any) -> dict[str, Any]:
        record["message"] = name
        if len(data) != pdo_map.length // 8:
            record["e2e"] = "wrong_length"
            return record
        pdo_map.on_message(pdo_map.cob_id, bytearray(data), record["t_s"])
        for var in pdo_map.map:
            key = _name(var.name)
            record["signals"][key] = var.raw
            record["units"][key] = getattr(var.od, "unit", "") or ""
            if var.index == 0x6041:
                record["labels"][key] = state_of(var.raw).lower()
            elif var.index == 0x6040:
                record["labels"][key] = (command_of(var.raw) or "none").replace("_", " ")
        return record

    def _emcy(self, record: dict[str, Any], data: bytes) -> dict[str, Any]:
        record["message"] = "EMCY"
        if len(data) != 8:
            record["e2e"] = "wrong_length"
            return record
        code, register = struct.unpack_from("<HB", data)
        record["signals"] = {"code": code, "register": register}
        desc = EmcyError(code, register, data[3:], record["t_s"]).get_desc()
        record["labels"] = {"code": "error reset" if code == 0 else (desc or "unknown")}
        return record

    def _sdo(self, record: dict[str, Any], data: bytes, *, request: bool) -> dict[str, Any]:
        record["message"] = "SDO_request" if request else "SDO_answer"
        if len(data) != 8:
            record["e2e"] = "wrong_length"
            return record
        command, index, subindex = struct.unpack_from("<BHB", data)
        specifier = command >> 5
        what = (SDO_REQUESTS if request else SDO_ANSWERS).get(specifier, "segment or block")
        obj = self._object(index, subindex)
        signals: dict[str, Any] = {"index": index, "subindex": subindex}
        labels = {"command": what, "index": _title(obj)}
        if what == "abort":
            code = struct.unpack_from("<L", data, 4)[0]
            signals["abort_code"] = code
            labels["abort_code"] = str(SdoAbortedError(code)).split(", ", 1)[-1]
        elif obj is not None and command & 0x02 and what in ("download", "upload answer"):
            size = 4 - ((command >> 2) & 0x3) if command & 0x01 else 4
            try:
                signals["value"] = obj.decode_raw(data[4 : 4 + size])
            except (struct.error, ValueError):
                pass
        record["signals"], record["labels"] = {"command": specifier, **signals}, labels
        return record


def decode_cia402_frames(frames: Iterable[can.Message], node_id: int) -> Iterator[dict[str, Any]]:
    """Each frame as a record (see the module's notes), in order."""
    traffic = Cia402Traffic(node_id)
    for frame in frames:
        yield traffic.decode(frame)


def format_cia402_record(r: dict[str, Any]) -> str:
    """One line: time, COB-ID, what it is, its values (hex for indices and codes) with their names."""
    parts = []
    for name, value in r["signals"].items():
        if name == "command" and (r["message"] == "NMT" or str(r["message"]).startswith("SDO")):
            parts.append(r["labels"].get("command", str(value)))
            continue
        shown = f"0x{value:04X}" if name in ("index", "code", "Statusword", "Controlword") else f"{value}"
        if name == "value" and isinstance(value, int) and value > 0xFFFF:
            shown = f"0x{value:08X}"
        if name == "abort_code":
            shown = f"0x{value:08X}"
        if name == "register":
            shown = f"0x{value:02X}"
        if name == "subindex":
            shown = f"{value:02X}"
        if isinstance(value, float):
            shown = f"{value:g}"
        unit = r["units"].get(name, "")
        label = r["labels"].get(name)
        parts.append(f"{name}={shown}" + (f" {unit}" if unit else "") + (f" ({label})" if label else ""))
    what = f"{r['message'] or '?':<14} {' '.join(parts) if parts else 'data ' + (r['data'] or '-')}"
    return f"{r['t_s']:14.6f}  0x{r['id']:03X}  {what}  {r['e2e']}"


__all__ = ["VERDICTS", "Cia402Traffic", "decode_cia402_frames", "format_cia402_record"]
