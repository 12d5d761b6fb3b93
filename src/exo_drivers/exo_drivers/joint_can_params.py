"""``joint_can_node``'s parameter table and its validation (pure: no ROS).

One table (:data:`PARAMETERS`, :mod:`exo_core.params`'s shape) gives the
node's declarations, the checks of :func:`validate_parameters`, and the
defaults the control cycle and the twin build the drives' units from.
"""

from __future__ import annotations

import math
from typing import Any

from exo_core.names import JOINT_NAMES, N_JOINTS
from exo_core.params import Param, Rule, Table, check_values

from .cia402 import MAX_CONSUMER_HEARTBEAT_TIME, watchdog_problem
from .errors import DriverInitializationError


def _buses(name: str, value: Any) -> str | None:
    # canopen_master imports canopen (about 80 ms): only a bus list to check needs it.
    from .canopen_master import parse_buses

    try:
        parse_buses(value)
    except DriverInitializationError as exc:
        return str(exc)
    return None


def _distinct_names(name: str, value: Any) -> str | None:
    if len(value) != N_JOINTS or len(set(value)) != N_JOINTS:
        return f"{name} needs {N_JOINTS} distinct names"
    return None


def _unit_signs(name: str, value: Any) -> str | None:
    return None if all(v in (1, -1) for v in value) else f"{name} values must be +1 or -1"


PARAMETERS: Table = {
    "joint_names": Param(list(JOINT_NAMES), "URDF joint names, in the order of node_ids.",
                         read_only=True, rule=Rule(f"{N_JOINTS} distinct names", _distinct_names)),
    "node_ids": Param([1, 2, 3, 4, 5, 6, 7], "CANopen node id of each joint's drive (1-127).",
                      read_only=True, length=N_JOINTS),
    "buses": Param(["can0=1,2,3", "can1=4,5,6", "can2=7"],
                   "CAN channels and their drives, 'channel=id,id'. A drive costs 230 µs a cycle "
                   "(TPDO1 8 bytes + RPDO1 4 bytes; velocity is derived from position) and the "
                   "SYNC 55 µs, worst-case bit stuffing: one 1 Mbit/s bus carries 3 drives at "
                   "1 kHz (74.5 %); a real bus above 90 % is refused.",
                   read_only=True, rule=Rule("'channel=id,id' each", _buses)),
    "can_channel": Param("", "If set, one bus on this channel carries every drive (overrides "
                         "buses), e.g. can0.", read_only=True),
    "can_interface": Param("socketcan", "python-can interface: socketcan on a robot, virtual "
                           "in one process, remote (python-can-remote on 127.0.0.1) between "
                           "processes.", read_only=True),
    "can_bitrate": Param(1_000_000, "CAN bitrate [bit/s].", read_only=True,
                         bounds=(10_000, 1_000_000)),
    "sync_period": Param(0.001, "SYNC period [s]: the control cycle.", read_only=True,
                         bounds=(0.0002, 0.1)),
    "sync_producer": Param(True, "Send the SYNC every sync_period; false when another node "
                           "produces it (a simulator's lock-step clock, another master).",
                           read_only=True),
    "heartbeat_period": Param(0.1, "Drives' producer heartbeat time [s] (object 0x1017).",
                              read_only=True, bounds=(0.01, 10.0)),
    "heartbeat_timeout": Param(0.35, "A drive whose heartbeat is older than this [s] takes the "
                               "arm's torque off.", bounds=(0.02, 30.0)),
    "master_node_id": Param(127, "The master's CANopen node id: its heartbeat (COB-ID 0x700 + "
                            "it, every master_heartbeat_period) is what each drive's consumer "
                            "heartbeat (0x1016) watches. Not a drive's id.", read_only=True,
                            bounds=(1, 127)),
    "master_heartbeat_period": Param(0.025, "Period of the master's own heartbeat [s].",
                                     read_only=True, bounds=(0.005, 1.0)),
    "consumer_heartbeat_time": Param(0.15, "Each drive's consumer heartbeat time for the "
                                     "master [s] (0x1016 sub 1, in ms): the master's heartbeat "
                                     "missing this long (the process killed, frozen, the bus "
                                     "cut) and the drive reacts by itself "
                                     "(abort_connection_option). At least twice "
                                     "master_heartbeat_period; at most 2 s: a person is "
                                     "strapped in, and until it expires a drive whose master "
                                     "died holds its last torque.", read_only=True,
                                     bounds=(0.01, MAX_CONSUMER_HEARTBEAT_TIME)),
    "abort_connection_option": Param(3, "Each drive's reaction to a lost connection (0x6007, "
                                     "CiA 402): 1 fault, 2 disable voltage, 3 quick stop (the "
                                     "drive brakes and holds). 0, no action, is refused.",
                                     read_only=True, bounds=(1, 3)),
    "rpdo_timeout": Param(0.2, "RPDO1 reception deadline on each drive [s] (event timer "
                          "0x1400 sub 5, in ms; EMCY 0x8250 and the abort connection reaction "
                          "when it expires): no RPDO1 that long, i.e. the master's CAN "
                          "receive/send thread hung (a hung ROS command loop is not caught: "
                          "that thread goes on sending zero torque). 0: off (a warning at "
                          "start-up). Written only with sync_producer (another node's SYNC "
                          "may pause; a warning at start-up); longer than command_timeout "
                          "and 3 sync periods; with sync_producer longer than cycle_timeout, "
                          "so that the master's own watchdog speaks first.", read_only=True,
                          bounds=(0.0, 65.535)),
    "command_timeout": Param(0.01, "A torque command older than this [s] is never applied "
                             "(zero torque instead).", bounds=(0.0005, 1.0)),
    "cycle_timeout": Param(0.1, "No complete cycle (every drive's TPDOs) for this long [s] "
                           "takes the arm's torque off.", bounds=(0.002, 5.0)),
    "missed_cycle_window": Param(1000, "Window of the missed-cycle budget [SYNC periods]: "
                                 "each cycle is numbered by the SYNCs of its bus, and a drive's "
                                 "TPDO1 that never came is a missed cycle (late ones are not).",
                                 bounds=(10, 1_000_000)),
    "missed_cycle_budget": Param(20, "Cycles one drive may miss within missed_cycle_window; "
                                 "one more takes the arm's torque off (CiA 402 Quick Stop): a "
                                 "link that loses frames, before it goes silent. Below the "
                                 "window. Counted per drive in diagnostics.",
                                 bounds=(0, 999_999)),
    "counts_per_rad": Param([16384 / (2 * math.pi)] * N_JOINTS, "Encoder counts per motor radian.",
                            read_only=True, length=N_JOINTS, bounds=(1e-3, 1e9)),
    "rated_torque": Param([1.0] * N_JOINTS, "Motor rated torque [N·m] (must match object 0x6076).",
                          read_only=True, length=N_JOINTS, bounds=(1e-6, 1e4)),
    "gear_ratio": Param([100.0] * N_JOINTS, "Motor turns per joint turn.", read_only=True,
                        length=N_JOINTS, bounds=(1e-3, 1e5)),
    "direction": Param([1] * N_JOINTS, "+1 or -1: motor sense against the URDF joint.",
                       read_only=True, length=N_JOINTS, rule=Rule("each +1 or -1", _unit_signs)),
    "offset": Param([0.0] * N_JOINTS, "Joint angle at zero counts [rad].", read_only=True,
                    length=N_JOINTS, bounds=(-10.0, 10.0)),
    "torque_limit": Param([60.0, 60.0, 40.0, 40.0, 15.0, 10.0, 10.0],
                          "Commanded joint torques are clipped to ± this [N·m] (URDF effort "
                          "limits).", length=N_JOINTS, bounds=(0.0, 1e4)),
    "eds_file": Param("", "EDS of the drives (default: the shipped config/cia402_drive.eds).",
                      read_only=True),
    "diagnostics_period": Param(1.0, "Period of the diagnostics message [s].", read_only=True,
                                bounds=(0.01, 60.0)),
}


def validate_parameters(values: dict[str, Any]) -> str | None:
    """Why a set of parameter values is refused, or None when it is fine (pure).

    Each value against the table (type, length, bounds, rule), then the
    cross-checks of the values given (the node passes the current values of the
    others, :data:`CROSS_CHECKED`): ``heartbeat_timeout`` > ``heartbeat_period``,
    ``consumer_heartbeat_time`` >= 2 · ``master_heartbeat_period``, ``master_node_id``
    no drive's, a non-zero ``rpdo_timeout`` > ``command_timeout`` and >= 3 ·
    ``sync_period``, and > ``cycle_timeout`` unless ``sync_producer`` is false (then
    it is not written), ``missed_cycle_budget`` < ``missed_cycle_window``.
    """
    problem = check_values(PARAMETERS, values)
    if problem is not None:
        return problem
    v = values
    if "heartbeat_timeout" in v and "heartbeat_period" in v and \
            v["heartbeat_timeout"] <= v["heartbeat_period"]:
        return "heartbeat_timeout must be longer than heartbeat_period"
    if "missed_cycle_budget" in v and "missed_cycle_window" in v and \
            v["missed_cycle_budget"] >= v["missed_cycle_window"]:
        return (f"missed_cycle_budget ({v['missed_cycle_budget']}) must be below "
                f"missed_cycle_window ({v['missed_cycle_window']}), or it can never be exceeded")
    return watchdog_problem(v)  # the master's constructor checks the same

#: Parameters of :func:`validate_parameters`'s cross-checks (a change of one is checked
#: against the current values of the others).
CROSS_CHECKED = ("heartbeat_period", "heartbeat_timeout", "consumer_heartbeat_time",
                 "master_heartbeat_period", "master_node_id", "node_ids", "rpdo_timeout",
                 "command_timeout", "sync_period", "cycle_timeout", "sync_producer",
                 "missed_cycle_window", "missed_cycle_budget")
