"""Files a package ships: its ROS install's ``share/<package>/``, else the source tree."""

from __future__ import annotations

from pathlib import Path


def shipped_file(package: str, relative: str, source: Path) -> Path:
    """``share/<package>/<relative>`` of a ROS install (ament index) when it is there,
    else ``source`` (the copy in the source tree, for an editable install).

    :param package: the ROS package that installs the file.
    :param relative: its path below the package's share directory.
    :param source: the source tree's copy.
    :raises FileNotFoundError: when neither is a file, naming both places (a package
        installed without its data files and found by no ament index).
    """
    tried: list[str] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # no ament index: a plain source checkout
        tried.append("no ament index (ament_index_python is not importable)")
    else:
        try:
            installed = Path(get_package_share_directory(package)) / relative
        except (PackageNotFoundError, ValueError, LookupError, OSError) as exc:
            tried.append(f"the ament index has no {package} ({exc})")
        else:
            if installed.is_file():
                return installed
            tried.append(f"{installed} is not a file")
    if source.is_file():
        return source
    raise FileNotFoundError(
        f"{package}'s {relative} was not found: {'; '.join(tried)}; nor is the source "
        f"tree's {source} (set AMENT_PREFIX_PATH to the install, e.g. source "
        f"install/setup.bash)")
