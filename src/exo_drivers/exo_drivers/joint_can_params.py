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
    "command_timeout": Param(0.01, "A torque command older than this [s] is never applied "
                             "(zero torque instead).", bounds=(0.0005, 1.0)),
    "cycle_timeout": Param(0.1, "No complete cycle (every drive's TPDOs) for this long [s] "
                           "takes the arm's torque off.", bounds=(0.002, 5.0)),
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

    Each value against the table (type, length, bounds, rule), then
    ``heartbeat_timeout`` > ``heartbeat_period`` when both are given (the node
    passes the current value of the other one).
    """
    problem = check_values(PARAMETERS, values)
    if problem is None and "heartbeat_timeout" in values and "heartbeat_period" in values and \
            values["heartbeat_timeout"] <= values["heartbeat_period"]:
        problem = "heartbeat_timeout must be longer than heartbeat_period"
    return problem
