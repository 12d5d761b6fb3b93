"""Arm description (URDF) of an EXO-UL8-class upper-limb exoskeleton."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SIDES = ("right", "left")


def urdf_path(side: str = "right") -> Path:
    """Path of the shipped URDF of one arm.

    :param side: ``"right"`` or ``"left"``.
    :raises ValueError: for another side.
    """
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, not {side!r}")
    return Path(str(resources.files(__package__) / "urdf" / f"exo_ul8_{side}.urdf"))
