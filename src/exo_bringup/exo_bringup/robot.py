"""The robot file: which arms a robot has (pure: no rclpy, no ``launch``).

A plain YAML file (not a ROS 2 parameter file) that ``exo twin --robot``,
``exo bringup --robot`` and ``bimanual.launch.py robot:=`` read::

    arms:
      - namespace: right
        params: config_a.yaml     # ROS 2 parameter file, relative to this file's directory
      - namespace: left
        params: config_a.yaml
        port_base: 27200          # optional: the twin's ports (default: the namespace's)

Per arm: ``namespace`` (a ROS name, no slashes), ``params`` (the arm's ROS 2
parameter file: its sensors, filter and, on the robot, its buses and sensor
addresses), optional ``side`` (``right`` or ``left``: the URDF the fusion loads,
its ``side`` parameter; default the namespace when it is ``right`` or ``left``,
so one parameter file serves both arms) and optional ``port_base`` (the twin's
first port; its F/T boxes and CAN buses are
:func:`~exo_bringup.twin.twin_addresses` of it, which is also where the host's
drivers look against the twin). Any other key is refused.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_fusion.sensors import FusionError

from .twin import (CAN_PORT_OFFSET, FT_PORT_OFFSET, TwinAddresses, arm_addresses, port_base_of,
                   twin_addresses)

#: The keys of the file and of each arm.
TOP_KEYS = frozenset({"arms"})
ARM_KEYS = frozenset({"namespace", "params", "side", "port_base"})
#: The arms a URDF is shipped for (the fusion's ``side``).
SIDES = ("right", "left")


def side_of(namespace: str, side: str | None = None) -> str | None:
    """The URDF side of an arm: ``side`` if given, else its namespace when that is
    ``right`` or ``left`` (a left arm never runs the right URDF by default), else None
    (the parameter file's ``side``).

    :raises ValueError: for a ``side`` that is neither.
    """
    if side is not None:
        if side not in SIDES:
            raise ValueError(f"side must be one of {', '.join(SIDES)}, not {side!r}")
        return side
    name = namespace.strip().strip("/")
    return name if name in SIDES else None
REQUIRED_ARM_KEYS = ("namespace", "params")
#: A ROS name token: the namespace of each arm's nodes (``/right/fusion``).
_NAMESPACE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class ArmSpec:
    """One arm of a robot file.

    :param namespace: the arm's namespace, without slashes (``right``).
    :param params: its ROS 2 parameter file (absolute).
    :param port_base: the twin's first port (the file's or the namespace's default).
    :param side: the arm's URDF (``right``, ``left``): the fusion's ``side``, which
        overrides the parameter file's.
    """

    namespace: str
    params: Path
    port_base: int
    side: str = "right"

    @property
    def addresses(self) -> TwinAddresses:
        """Where this arm's twin listens (its file's F/T boxes and CAN buses) on 127.0.0.1.

        :raises exo_fusion.sensors.FusionError, ValueError: for a refused parameter file.
        """
        return arm_addresses(self.params, self.namespace, self.port_base)

    @property
    def ports(self) -> list[int]:
        """Every UDP port this arm's twin binds: a box per F/T sensor of its description
        and a bus per ``joint_can`` bus, from its parameter file (EXO-UL8's: 3 and 3).

        :raises exo_fusion.sensors.FusionError, ValueError: for a refused parameter file.
        """
        return list(self.addresses.ports)


@dataclass(frozen=True)
class Robot:
    """The arms of a robot file, in the file's order.

    :param path: the robot file (absolute).
    :param arms: its arms (at least one, namespaces and twin ports distinct).
    """

    path: Path
    arms: tuple[ArmSpec, ...]

    def __iter__(self) -> Iterator[ArmSpec]:
        return iter(self.arms)

    def __len__(self) -> int:
        return len(self.arms)

    @property
    def namespaces(self) -> list[str]:
        return [a.namespace for a in self.arms]

    def arm(self, namespace: str) -> ArmSpec:
        """The arm of ``namespace`` (``left``, ``/left``).

        :raises KeyError: for a namespace the file has not (the message lists them).
        """
        name = namespace.strip().strip("/")
        for a in self.arms:
            if a.namespace == name:
                return a
        raise KeyError(f"no arm {name!r} in {self.path} (arms: {', '.join(self.namespaces)})")


def _where(source: str, index: int | None) -> str:
    return source if index is None else f"{source}: arms[{index}]"


def parse_arms(data: Any, base_dir: str | Path, source: str = "robot file"
               ) -> tuple[ArmSpec, ...]:
    """The arms of a robot file's YAML data (pure apart from reading each arm's
    parameter file: its F/T sensors and buses give its twin's ports).

    :param data: what ``yaml.safe_load`` gave.
    :param base_dir: the directory the ``params`` paths are relative to.
    :param source: how to name the file in messages.
    :raises ValueError: naming the problem: not a mapping, an unknown or missing
        key, a value of the wrong type, a bad or duplicate namespace, a parameter
        file that does not exist or is refused, a port base out of range, or two arms
        whose twin ports overlap.
    """
    base = Path(base_dir)
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a mapping with 'arms', not "
                         f"{type(data).__name__}")
    unknown = sorted(str(k) for k in set(data) - TOP_KEYS)
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))} "
                         f"(expected: arms)")
    arms_data = data.get("arms")
    if not isinstance(arms_data, list) or not arms_data:
        raise ValueError(f"{source}: 'arms' must be a non-empty list of arms, not "
                         f"{arms_data!r}")
    arms: list[ArmSpec] = []
    owner: dict[int, str] = {}  # twin port -> namespace of the arm that binds it
    for i, entry in enumerate(arms_data):
        where = _where(source, i)
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}: expected a mapping (namespace, params[, port_base]), "
                             f"not {type(entry).__name__}")
        unknown = sorted(str(k) for k in set(entry) - ARM_KEYS)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} "
                             f"(expected: {', '.join(sorted(ARM_KEYS))})")
        for key in REQUIRED_ARM_KEYS:
            if key not in entry:
                raise ValueError(f"{where}: missing {key!r}")
        namespace, params = entry["namespace"], entry["params"]
        if not isinstance(namespace, str):
            raise ValueError(f"{where}: namespace must be a string, not {namespace!r}")
        name = namespace.strip().strip("/")
        if not _NAMESPACE.fullmatch(name):
            raise ValueError(f"{where}: namespace {namespace!r} is not a ROS name "
                             "(letters, digits, '_'; not starting with a digit)")
        if any(a.namespace == name for a in arms):
            raise ValueError(f"{where}: duplicate namespace {name!r}")
        if not isinstance(params, str) or not params.strip():
            raise ValueError(f"{where}: params must be a file path (a string), not {params!r}")
        path = (base / params).resolve()
        if not path.is_file():
            raise ValueError(f"{where}: parameter file {params!r} not found ({path})")
        port_base = entry.get("port_base")
        if port_base is None:
            port_base = port_base_of(name)
        elif isinstance(port_base, bool) or not isinstance(port_base, int):
            raise ValueError(f"{where}: port_base must be an integer, not {port_base!r}")
        try:
            twin_addresses(name, port_base)  # the range check
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        try:  # one rule for every start path: the file's side, else the namespace's
            side = side_of(name, entry.get("side"))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        if side is None:
            raise ValueError(f"{where}: side missing: the arm /{name} needs side: right or "
                             "left (the URDF its fusion loads; only the namespaces right and "
                             "left give it)")
        arm = ArmSpec(name, path, int(port_base), side)
        try:  # the arm's own boxes and buses (its file's description and joint_can)
            ports = arm.ports
        except (FusionError, ValueError) as exc:
            raise ValueError(f"{where}: parameter file {params!r}: "
                             f"{' '.join(str(exc).split())}") from None
        for port in ports:
            if port in owner:
                raise ValueError(f"{where}: the twin ports of /{name} (port_base {port_base}) "
                                 f"overlap those of /{owner[port]} (port {port}; a twin binds "
                                 f"base+{FT_PORT_OFFSET}.. for its F/T boxes and "
                                 f"base+{CAN_PORT_OFFSET}.. for its CAN buses)")
            owner[port] = name
        arms.append(arm)
    return tuple(arms)


def load_robot(path: str | Path) -> Robot:
    """Read a robot file.

    :raises ValueError: for a file that cannot be read, is no YAML, or is refused
        by :func:`parse_arms` (the message names the file and the problem).
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"robot file {path}: cannot be read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"robot file {path}: not YAML ({' '.join(str(exc).split())})") from None
    return Robot(path.resolve(), parse_arms(data, path.resolve().parent, str(path)))


def devices(arm: ArmSpec) -> dict[str, str]:
    """The robot's devices this arm's drivers open (not against a twin): each CAN
    channel of ``joint_can`` (``can_interface:channel``) and each active F/T sensor's Net F/T
    box (``address:port``), with the nodes' defaults for what the file does not set;
    device -> what in the arm opens it.

    :raises exo_fusion.sensors.FusionError: for a parameter file that is refused.
    """
    from exo_core.params import table_values
    from exo_drivers.ft_sensor_params import parameter_table
    from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
    from exo_fusion.params import load_config, read_parameter_file

    out: dict[str, str] = {}
    can = table_values(CAN_PARAMETERS, read_parameter_file(arm.params, "joint_can"))
    channels = [can["can_channel"]] if can["can_channel"] else \
        [str(b).split("=", 1)[0].strip() for b in can["buses"]]
    for channel in channels:
        out[f"CAN {can['can_interface']}:{channel}"] = "joint_can"
    config = load_config(arm.params)
    for sensor in config.sensors:
        if config.arm.kind(sensor) != "wrench":  # a joint torque sensor comes with its drive
            continue
        node = f"ft_{sensor}"
        ft = table_values(parameter_table(sensor), read_parameter_file(arm.params, node))
        out[f"F/T box {ft['address']}:{ft['port']}"] = node
    return out


def shared_devices(robot: Robot) -> list[str]:
    """Devices of the robot that two of its arms would both open on the robot itself
    (a CAN channel, an F/T box): one sentence each; empty when every arm has its own.
    Two arms on one bus would both be masters of drives 1-7 (both send SYNC, NMT,
    RPDOs), one physical arm commanded twice and the other not at all.

    :raises exo_fusion.sensors.FusionError: for a parameter file that is refused.
    """
    owner: dict[str, tuple[str, str]] = {}
    out = []
    for arm in robot:
        for device, user in devices(arm).items():
            if device in owner:
                other, other_user = owner[device]
                out.append(f"/{arm.namespace}'s {user} and /{other}'s {other_user} both open "
                           f"{device}")
            else:
                owner[device] = (arm.namespace, user)
    return out


def check_own_devices(robot: Robot) -> None:
    """Refuse a robot whose arms share a device on the robot itself (not against a
    twin, which gives each arm its own ports).

    :raises ValueError: naming the robot file and every shared device.
    :raises exo_fusion.sensors.FusionError: for a parameter file that is refused.
    """
    shared = shared_devices(robot)
    if shared:
        raise ValueError(f"robot file {robot.path}: on the robot (without --emulate or "
                         f"--twin) " + "; ".join(shared) + ": give each arm a parameter "
                         "file with its own joint_can buses and ft_<sensor> addresses")


def per_arm_commands(robot: Robot, exo: Sequence[str], *, twin: bool = False,
                     seconds: float | None = None) -> list[list[str]]:
    """The command line of each arm's own process: a plain single-arm ``exo bringup``
    (the design's answer where one process cannot hold both arms at 1 kHz).

    :param exo: how to run the ``exo`` command (``[sys.executable, "-m", "exo_tools.cli"]``).
    :param twin: against a running twin of the robot (``--twin`` on the arm's port base).
    :param seconds: each arm stops after this long.
    """
    out = []
    for arm in robot:
        cmd = [*exo, "bringup", str(arm.params), "--namespace", arm.namespace,
               "--side", arm.side]
        if twin:
            cmd += ["--twin", "--port-base", str(arm.port_base)]
        if seconds is not None:
            cmd += ["--seconds", repr(float(seconds))]
        out.append(cmd)
    return out


__all__ = ["ArmSpec", "Robot", "check_own_devices", "devices", "load_robot", "parse_arms",
           "per_arm_commands", "shared_devices"]
