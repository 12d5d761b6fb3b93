"""Files a package ships: its ROS install's ``share/<package>/``, else the source tree."""

from __future__ import annotations

from pathlib import Path


def shipped_file(package: str, relative: str, source: Path) -> Path:
    """``share/<package>/<relative>`` of a ROS install (ament index) when it is there,
    else ``source`` (the copy in the source tree, for an editable install).

    :param package: the ROS package that installs the file.
    :param relative: its path below the package's share directory.
    :param source: the source tree's copy.
    """
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # no ament index: a plain source checkout
        return source
    try:
        installed = Path(get_package_share_directory(package)) / relative
    except (PackageNotFoundError, ValueError, LookupError, OSError):
        return source
    return installed if installed.is_file() else source
