"""The object dictionary of the emulated (and expected) CiA 402 joint drive.

``config/cia402_drive.eds`` is written by this module
(``python -m exo_drivers.eds``); a test checks that the file is up to date.
The objects are the CiA 301 communication objects the driver configures and
the CiA 402 objects of cyclic synchronous torque mode (see
``docs/reference/cia402.md`` and canopen's ``examples/eds/e35.eds``): four
RPDOs and four TPDOs (sub 5: the event timer, on RPDOs their reception
deadline), producer and consumer heartbeat (0x1017, 0x1016), the abort
connection option code (0x6007) and 0x6040-0x6077.
"""

from __future__ import annotations

import io
import re
import sys
from pathlib import Path

from canopen import objectdictionary as od
from canopen.objectdictionary import datatypes as dt
from canopen.objectdictionary import eds as eds_format

from exo_core.files import shipped_file

from . import cia402


def _var(name: str, index: int, subindex: int, data_type: int, access: str = "rw",
         default: int | str | None = None, pdo: bool = False, relative: bool = False
         ) -> od.ODVariable:
    var = od.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    var.pdo_mappable = pdo
    var.relative = relative
    return var


def _record(name: str, index: int, members: list[od.ODVariable]) -> od.ODRecord:
    rec = od.ODRecord(name, index)
    for m in members:
        rec.add_member(m)
    return rec


def build_object_dictionary() -> od.ObjectDictionary:
    """The drive's object dictionary (communication + CiA 402 CST objects)."""
    d = od.ObjectDictionary()
    d.device_information.product_name = "EXO-UL8 joint drive (CiA 402, emulated)"
    d.device_information.vendor_name = "exo-ul8 stack"
    d.device_information.nr_of_RXPDO = 4
    d.device_information.nr_of_TXPDO = 4
    d.device_information.allowed_baudrates = {1_000_000}
    for obj in (
        _var("Device type", 0x1000, 0, dt.UNSIGNED32, "ro", 0x00020192),  # CiA 402 servo
        _var("Error register", 0x1001, 0, dt.UNSIGNED8, "ro", 0),
        _var("COB-ID SYNC", 0x1005, 0, dt.UNSIGNED32, "rw", 0x80),
        _var("Communication cycle period", 0x1006, 0, dt.UNSIGNED32, "rw", 1000),
        _var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, "rw", 0),
    ):
        d.add_object(obj)
    # CiA 301: the master's heartbeat, watched by the drive (one producer is enough).
    consumer = od.ODArray("Consumer heartbeat time", cia402.CONSUMER_HEARTBEAT_TIME)
    consumer.add_member(_var("Highest sub-index supported", cia402.CONSUMER_HEARTBEAT_TIME, 0,
                             dt.UNSIGNED8, "ro", 1))
    consumer.add_member(_var("Consumer heartbeat time 1", cia402.CONSUMER_HEARTBEAT_TIME, 1,
                             dt.UNSIGNED32, "rw", 0))
    d.add_object(consumer)
    d.add_object(_record("Identity object", 0x1018, [
        _var("Number of entries", 0x1018, 0, dt.UNSIGNED8, "ro", 4),
        _var("Vendor-ID", 0x1018, 1, dt.UNSIGNED32, "ro", 0),
        _var("Product code", 0x1018, 2, dt.UNSIGNED32, "ro", 402),
        _var("Revision number", 0x1018, 3, dt.UNSIGNED32, "ro", 1),
        _var("Serial number", 0x1018, 4, dt.UNSIGNED32, "ro", 0),
    ]))
    for n in range(4):
        for base, kind, cob in ((0x1400, "RPDO", 0x200), (0x1800, "TPDO", 0x180)):
            index = base + n
            members = [
                _var("Highest sub-index supported", index, 0, dt.UNSIGNED8, "ro", 5),
                _var(f"COB-ID used by {kind}", index, 1, dt.UNSIGNED32, "rw",
                     cob + 0x100 * n, relative=True),
                _var("Transmission type", index, 2, dt.UNSIGNED8, "rw", 1),
                _var("Inhibit time", index, 3, dt.UNSIGNED16, "rw", 0),
                _var("Event timer", index, 5, dt.UNSIGNED16, "rw", 0),
            ]
            d.add_object(_record(f"{kind} communication parameter {n + 1}", index, members))
            mindex = index + 0x200
            mapping = [_var("Number of mapped objects", mindex, 0, dt.UNSIGNED8, "rw", 0)]
            mapping += [_var(f"Mapped object {k}", mindex, k, dt.UNSIGNED32, "rw", 0)
                        for k in range(1, 9)]
            d.add_object(_record(f"{kind} mapping parameter {n + 1}", mindex, mapping))
    for obj in (
        # CiA 402 default 1 (fault); the master writes 3 (quick stop).
        _var("Abort connection option code", cia402.ABORT_CONNECTION_OPTION, 0, dt.INTEGER16,
             "rw", cia402.ABORT_FAULT),
        _var("Controlword", cia402.CONTROLWORD, 0, dt.UNSIGNED16, "rw", 0, pdo=True),
        _var("Statusword", cia402.STATUSWORD, 0, dt.UNSIGNED16, "ro", 0, pdo=True),
        _var("Modes of operation", cia402.MODES_OF_OPERATION, 0, dt.INTEGER8, "rw", 0, pdo=True),
        _var("Modes of operation display", cia402.MODES_OF_OPERATION_DISPLAY, 0, dt.INTEGER8,
             "ro", 0, pdo=True),
        _var("Position actual value", cia402.POSITION_ACTUAL, 0, dt.INTEGER32, "ro", 0, pdo=True),
        _var("Velocity actual value", cia402.VELOCITY_ACTUAL, 0, dt.INTEGER32, "ro", 0, pdo=True),
        _var("Target torque", cia402.TARGET_TORQUE, 0, dt.INTEGER16, "rw", 0, pdo=True),
        _var("Motor rated torque", cia402.MOTOR_RATED_TORQUE, 0, dt.UNSIGNED32, "rw", 1000),
        _var("Torque actual value", cia402.TORQUE_ACTUAL, 0, dt.INTEGER16, "ro", 0, pdo=True),
    ):
        d.add_object(obj)
    d.add_object(_record("Interpolation time period", 0x60C2, [
        _var("Highest sub-index supported", 0x60C2, 0, dt.UNSIGNED8, "ro", 2),
        _var("Interpolation time period value", 0x60C2, 1, dt.UNSIGNED8, "rw", 1),
        _var("Interpolation time index", 0x60C2, 2, dt.INTEGER8, "rw", -3),
    ]))
    d.add_object(_var("Supported drive modes", 0x6502, 0, dt.UNSIGNED32, "ro",
                      1 << (cia402.MODE_CYCLIC_SYNC_TORQUE - 1)))
    return d


def default_eds_path() -> Path:
    """The shipped EDS: ``share/exo_drivers/`` when installed, else ``config/`` of the repo."""
    return shipped_file("exo_drivers", "cia402_drive.eds",
                        Path(__file__).resolve().parents[3] / "config" / "cia402_drive.eds")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else default_eds_path()
    path.write_text(eds_text())
    return 0


def eds_text() -> str:
    """The EDS of :func:`build_object_dictionary`, PDO COB-IDs relative to the node id."""
    buffer = io.StringIO()
    # Fixed dates, so that the file only changes when the dictionary does.
    stamp = {"CreationDate": "12-13-2026", "CreationTime": "12:00AM",
             "ModificationDate": "12-13-2026", "ModificationTime": "12:00AM"}
    eds_format.export_eds(build_object_dictionary(), buffer, file_info=stamp)
    # canopen writes relative COB-IDs as plain numbers; CiA 306 spells them $NODEID+...
    return re.sub(r"(\[1[48]0[0-3]sub1\][^\[]*?DefaultValue=)(0x[0-9A-F]+)",
                  r"\1$NODEID+\2", buffer.getvalue())


if __name__ == "__main__":
    raise SystemExit(main())
