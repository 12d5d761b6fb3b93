"""ROS 2 message definitions as rosbag2 Jazzy records them, type names and CDR bytes.

:func:`message_definition` builds a type's schema the way rosbag2's
``LocalMessageDefinitionSource`` does (the ``.msg`` text and its dependencies,
concatenated with ``====...`` / ``MSG: pkg/Type`` lines), from the ``share/``
directories of ``AMENT_PREFIX_PATH`` and of the venv (where the PyPI ROS wheels put it).
"""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path
from typing import Any

from .errors import DefinitionNotFoundError

SEPARATOR = "=" * 80 + "\n"  # between the definitions of a schema (rosbag2, mcap ros2 profile)

# Field types of a .msg ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"), rosbag2's regex verbatim.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


def _prefixes() -> list[Path]:
    """Install prefixes to look for ``share/<pkg>/``: ``AMENT_PREFIX_PATH``, then the venv
    (the PyPI ROS wheels install their share/ there and set no AMENT_PREFIX_PATH)."""
    paths = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    out: list[Path] = []
    for p in [*paths, Path(sys.prefix)]:
        if p not in out:
            out.append(p)
    return out


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Name`` or ``pkg/Name`` -> (pkg, namespace, Name).

    :raises DefinitionNotFoundError: for a malformed name.
    """
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise DefinitionNotFoundError(type_name, "not a ROS 2 message type name (pkg/msg/Type)")
    return match[1], match[2] or "msg", match[3]


def _interface_file(type_name: str, ext: str) -> Path | None:
    """The installed ``share/<pkg>/<namespace>/<Name><ext>`` of a type (first prefix wins).

    :raises DefinitionNotFoundError: for a malformed type name.
    """
    package, namespace, name = _split_type(type_name)
    for prefix in _prefixes():
        candidate = prefix / "share" / package / namespace / f"{name}{ext}"
        if candidate.is_file():
            return candidate
    return None


def message_definition(type_name: str) -> tuple[str, str]:
    """The schema of ``type_name`` as rosbag2 Jazzy records it: ``(encoding, text)``.

    ``ros2msg``: the type's ``.msg`` text, then for each dependency (depth first,
    each once, in sorted order per file) ``"\\n" + "="*80 + "\\nMSG: pkg/Type\\n"`` and
    its text. Types without a ``.msg`` fall back to ``ros2idl`` (``IDL: `` lines).

    :raises DefinitionNotFoundError: when the definition files are not installed.
    """
    def load(identifier: str, ext: str) -> tuple[str, list[str]]:
        path = _interface_file(identifier, ext)
        if path is None:
            raise DefinitionNotFoundError(identifier, f"no {ext} definition installed under "
                                          f"{', '.join(str(p / 'share') for p in _prefixes())}")
        text = path.read_text(encoding="utf-8")
        package = _split_type(identifier)[0]
        if ext == ".msg":
            deps = set()
            for match in _MSG_FIELD_TYPE.finditer(text):
                dep = match[1]
                if dep not in _PRIMITIVES:
                    deps.add(dep if "/" in dep else f"{package}/{dep}")
        else:
            deps = {m[1] for m in _IDL_INCLUDE.finditer(text)}
        return text, sorted(deps)  # std::set<std::string> order

    def full_text(ext: str, tag: str) -> str:
        seen: set[str] = set()

        def append(identifier: str, depth: int) -> str:
            if depth <= 0:
                raise DefinitionNotFoundError(type_name, "definition nests too deeply")
            text, deps = load(identifier, ext)
            for dep in deps:
                if dep not in seen:
                    seen.add(dep)
                    text += "\n" + SEPARATOR + f"{tag}: {dep}\n" + append(dep, depth - 1)
            return text
        return append(type_name, 50)

    try:
        return "ros2msg", full_text(".msg", "MSG")
    except DefinitionNotFoundError:
        if _interface_file(type_name, ".idl") is None:
            raise
        return "ros2idl", SEPARATOR + f"IDL: {type_name}\n" + full_text(".idl", "IDL")


def type_description_hash(type_name: str) -> str:
    """The type's RIHS01 hash from its installed ``.json`` type description ('' if none).

    :raises DefinitionNotFoundError: for a malformed type name.
    """
    path = _interface_file(type_name, ".json")
    if path is None:
        return ""
    with suppress(ValueError, KeyError, TypeError):
        for entry in json.loads(path.read_text(encoding="utf-8"))["type_hashes"]:
            if entry["type_name"] == type_name:
                return str(entry["hash_string"])
    return ""


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type`` (imported from ``pkg.msg``).

    :raises DefinitionNotFoundError: when it is not installed.
    """
    package, namespace, name = _split_type(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError) as exc:
        raise DefinitionNotFoundError(type_name, f"no Python message class ({exc})") from None


def type_name_of(cls: type) -> str:
    """``sensor_msgs/msg/JointState`` for the class ``sensor_msgs.msg.JointState``."""
    parts = cls.__module__.split(".")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}" if len(parts) >= 2 else cls.__name__


_ENCODERS: dict[str, Callable[[Any], bytes]] = {}


def cdr_bytes(msg: Any) -> bytes:
    """``msg`` (an rclpy message) as the CDR bytes a publisher puts on the wire.

    Not ``rclpy.serialization.serialize_message``: in this rclpy wheel its buffer has
    uninitialised padding and 8 stray bytes at the end, which strict readers
    (``rosbags``) refuse. mcap-ros2-support's encoder, built from the installed
    definition, gives the exact wire bytes (checked against a raw subscription).

    :raises DefinitionNotFoundError: if the type's definition is not installed.
    """
    from mcap_ros2._dynamic import serialize_dynamic  # what mcap_ros2.writer uses

    type_name = type_name_of(type(msg))
    encoder = _ENCODERS.get(type_name)
    if encoder is None:
        encoding, text = message_definition(type_name)
        if encoding != "ros2msg":
            raise DefinitionNotFoundError(type_name, "no .msg definition to encode it with")
        encoder = _ENCODERS[type_name] = serialize_dynamic(type_name, text)[type_name]
    return encoder(msg)
