"""``joint_can_node``'s parameter table and its validation (pure: no ROS).

One table gives the node's declarations (with :func:`exo_drivers.joint_can_node`'s
descriptors), the checks of :func:`validate_parameters`, and the defaults the
control cycle and the twin build the drives' units from.
"""

from __future__ import annotations

import math
from typing import Any

from .canopen_master import parse_buses
from .errors import DriverInitializationError

JOINT_NAMES = ["shoulder_abduction", "shoulder_flexion", "shoulder_rotation", "elbow_flexion",
               "forearm_pronation", "wrist_flexion", "wrist_deviation"]
N = len(JOINT_NAMES)

#: name -> (default, description, read_only, range)
PARAMETERS: dict[str, tuple[Any, str, bool, tuple[float, float] | None]] = {
    "joint_names": (JOINT_NAMES, "URDF joint names, in the order of node_ids.", True, None),
    "node_ids": ([1, 2, 3, 4, 5, 6, 7], "CANopen node id of each joint's drive (1-127).",
                 True, None),
    "buses": (["can0=1,2,3", "can1=4,5,6", "can2=7"],
              "CAN channels and their drives, 'channel=id,id'. A drive costs 230 µs a cycle "
              "(TPDO1 8 bytes + RPDO1 4 bytes; velocity is derived from position) and the "
              "SYNC 55 µs, worst-case bit stuffing: one 1 Mbit/s bus carries 3 drives at "
              "1 kHz (74.5 %); a real bus above 90 % is refused.",
              True, None),
    "can_channel": ("", "If set, one bus on this channel carries every drive (overrides "
                    "buses), e.g. can0.", True, None),
    "can_interface": ("socketcan", "python-can interface: socketcan on a robot, virtual "
                      "in one process, remote (python-can-remote on 127.0.0.1) between processes.",
                      True, None),
    "can_bitrate": (1_000_000, "CAN bitrate [bit/s].", True, (10_000, 1_000_000)),
    "sync_period": (0.001, "SYNC period [s]: the control cycle.", True, (0.0002, 0.1)),
    "sync_producer": (True, "Send the SYNC every sync_period; false when another node "
                      "produces it (a simulator's lock-step clock, another master).", True, None),
    "heartbeat_period": (0.1, "Drives' producer heartbeat time [s] (object 0x1017).",
                         True, (0.01, 10.0)),
    "heartbeat_timeout": (0.35, "A drive whose heartbeat is older than this [s] takes the "
                          "arm's torque off.", False, (0.02, 30.0)),
    "command_timeout": (0.01, "A torque command older than this [s] is never applied "
                        "(zero torque instead).", False, (0.0005, 1.0)),
    "cycle_timeout": (0.1, "No complete cycle (every drive's TPDOs) for this long [s] takes "
                      "the arm's torque off.", False, (0.002, 5.0)),
    "counts_per_rad": ([16384 / (2 * math.pi)] * N, "Encoder counts per motor radian.",
                       True, (1e-3, 1e9)),
    "rated_torque": ([1.0] * N, "Motor rated torque [N·m] (must match object 0x6076).",
                     True, (1e-6, 1e4)),
    "gear_ratio": ([100.0] * N, "Motor turns per joint turn.", True, (1e-3, 1e5)),
    "direction": ([1] * N, "+1 or -1: motor sense against the URDF joint.", True, None),
    "offset": ([0.0] * N, "Joint angle at zero counts [rad].", True, (-10.0, 10.0)),
    "torque_limit": ([60.0, 60.0, 40.0, 40.0, 15.0, 10.0, 10.0],
                     "Commanded joint torques are clipped to ± this [N·m] (URDF effort limits).",
                     False, (0.0, 1e4)),
    "eds_file": ("", "EDS of the drives (default: the shipped config/cia402_drive.eds).",
                 True, None),
    "diagnostics_period": (1.0, "Period of the diagnostics message [s].", True, (0.01, 60.0)),
}

_PER_JOINT = ("node_ids", "counts_per_rad", "rated_torque", "gear_ratio", "direction", "offset",
              "torque_limit")


def validate_parameters(values: dict[str, Any]) -> str | None:
    """Why a set of parameter values is refused, or None when it is fine (pure)."""
    for name, value in values.items():
        if name not in PARAMETERS:
            continue
        default, _, _, bounds = PARAMETERS[name]
        if name in _PER_JOINT and len(value) != N:
            return f"{name} needs {N} values, not {len(value)}"
        items = value if isinstance(default, list) else [value]
        for v in items:
            if isinstance(v, float) and not math.isfinite(v):
                return f"{name} must be finite"
            if bounds is not None and isinstance(v, (int, float)) and not \
                    bounds[0] <= v <= bounds[1]:
                return f"{name} must be within [{bounds[0]:g}, {bounds[1]:g}], not {v}"
        if name == "direction" and any(v not in (1, -1) for v in value):
            return "direction values must be +1 or -1"
        if name == "joint_names" and (len(value) != N or len(set(value)) != N):
            return f"joint_names needs {N} distinct names"
        if name == "buses":
            try:
                parse_buses(value)
            except DriverInitializationError as exc:
                return str(exc)
    if "heartbeat_timeout" in values and "heartbeat_period" in values and \
            values["heartbeat_timeout"] <= values["heartbeat_period"]:
        return "heartbeat_timeout must be longer than heartbeat_period"
    return None
