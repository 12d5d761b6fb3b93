"""Check a colcon install tree: every console script a package declares must be
an executable under ``install/<pkg>/lib/<pkg>/`` (where ``ros2 run`` looks),
every launch file of ``src/<pkg>/launch/`` must be in ``install/<pkg>/share/<pkg>/launch/``
(where ``ros2 launch`` looks), and every module of ``src/<pkg>/<pkg>/`` must be in the
package's ``site-packages/<pkg>/`` (a package without ``__init__.py`` installs none).

Usage: python tools/check_install.py INSTALL_DIR SRC_DIR
"""

from __future__ import annotations

import ast
import os
import sys
from pathlib import Path


def declared_scripts(setup_py: Path) -> list[str]:
    """Console-script names in a setup.py's ``entry_points`` (read, not run)."""
    tree = ast.parse(setup_py.read_text(), str(setup_py))
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            points = ast.literal_eval(node.value)
            return [spec.split("=")[0].strip() for spec in points.get("console_scripts", [])]
    return []


def main(argv: list[str]) -> int:
    install, src = Path(argv[1]), Path(argv[2])
    problems: list[str] = []
    checked = 0
    launch_files = 0
    modules = 0
    for setup_py in sorted(src.glob("*/setup.py")):
        pkg = setup_py.parent.name
        if not (install / pkg / "share" / pkg / "package.xml").is_file():
            problems.append(f"{pkg}: not installed (no share/{pkg}/package.xml)")
            continue
        marker = install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg
        if not marker.is_file():
            problems.append(f"{pkg}: ament index marker missing")
        for script in declared_scripts(setup_py):
            exe = install / pkg / "lib" / pkg / script
            checked += 1
            if not (exe.is_file() and os.access(exe, os.X_OK)):
                problems.append(f"{pkg}: executable {script!r} missing at {exe}")
        for module in sorted((setup_py.parent / pkg).glob("*.py")):
            modules += 1
            installed = list((install / pkg / "lib").glob(
                f"python3*/site-packages/{pkg}/{module.name}"))
            if not installed:
                problems.append(f"{pkg}: module {module.name!r} not installed "
                                f"(lib/python3*/site-packages/{pkg}/)")
        for launch in sorted((setup_py.parent / "launch").glob("*.launch.py")):
            launch_files += 1
            installed = install / pkg / "share" / pkg / "launch" / launch.name
            if not installed.is_file():
                problems.append(f"{pkg}: launch file {launch.name!r} missing at {installed}")
    for p in problems:
        print(f"check_install: {p}", file=sys.stderr)
    if launch_files:
        print(f"check_install: {launch_files} launch files checked")
    print(f"check_install: {modules} modules checked")
    print(f"check_install: {checked} executables checked, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
