"""The package graph: every ``package.xml`` lists exactly what its package imports, the
``exo_*`` graph is acyclic, and the layers keep their places (fusion and admittance
without the drivers, the simulation without the tools, the pure modules without rclpy).

Imports are read with :mod:`ast` from every ``.py`` file a package installs
(``src/<pkg>/<pkg>/``, ``src/<pkg>/launch/``), top-level and inside functions.
"""

from __future__ import annotations

import ast
import graphlib
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import REPO

SRC = REPO / "src"

#: Imported modules that are not a ROS package of their own name, and their rosdep key.
#: None: no rosdep key, a pip package pinned in requirements.txt and installed by
#: docker/Dockerfile (the package.xml says so in a comment).
MODULE_KEYS: dict[str, str | None] = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "can": "python3-can",
    "matplotlib": "python3-matplotlib",
    "pinocchio": "pinocchio",
    "canopen": "python3-canopen-pip",  # rosdep's pip key: rosdep installs it with pip
    "mcap": None,  # mcap: no rosdep key (exo_bag)
    "mcap_ros2": None,  # mcap-ros2-support: no rosdep key (exo_bag)
}
#: ROS packages imported under their own name (besides exo_* and the interface packages).
ROS_PACKAGES = frozenset({"rclpy", "launch", "launch_ros", "ament_index_python"})
#: Dependency kinds that are not the code's imports.
NOT_IMPORTS = ("test_depend", "buildtool_depend", "doc_depend")


def package_dirs(src: Path = SRC) -> dict[str, Path]:
    """The packages under ``src``: name -> directory (one with a package.xml)."""
    return {p.parent.name: p.parent for p in sorted(src.glob("*/package.xml"))}


def declared(package_xml: Path) -> set[str]:
    """The run-time dependencies a package.xml declares (``exec_depend`` and ``depend``)."""
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for e in root if e.tag in ("exec_depend", "depend") and e.text}


def _sources(pkg_dir: Path) -> list[Path]:
    """The .py files a package installs: its Python package and its launch files."""
    return sorted((pkg_dir / pkg_dir.name).rglob("*.py")) + \
        sorted((pkg_dir / "launch").glob("*.py"))


def imported_modules(pkg_dir: Path) -> dict[str, set[str]]:
    """Top-level module names the package's files import (absolute imports, anywhere in
    a file) -> the files that import them."""
    found: dict[str, set[str]] = {}
    for path in _sources(pkg_dir):
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(
                    str(path.relative_to(pkg_dir.parent)))
    return found


def dependency_of(module: str, packages: set[str]) -> str | None:
    """The package.xml key a module needs (None: nothing to declare).

    :raises KeyError: for a third-party module :data:`MODULE_KEYS` does not know.
    """
    if module in sys.stdlib_module_names:
        return None
    if module in packages or module in ROS_PACKAGES or \
            module.endswith(("_msgs", "_srvs", "_interfaces")):
        return module
    return MODULE_KEYS[module]


def problems(src: Path = SRC) -> list[str]:
    """Everything wrong with the packages under ``src`` (empty: none)."""
    dirs = package_dirs(src)
    out: list[str] = []
    graph: dict[str, set[str]] = {}
    for name, pkg_dir in dirs.items():
        root = ET.parse(pkg_dir / "package.xml").getroot()
        if root.findtext("name") != name:
            out.append(f"{name}: package.xml names {root.findtext('name')!r}")
        needed: dict[str, set[str]] = {}
        for module, files in imported_modules(pkg_dir).items():
            if module == name:
                continue
            try:
                key = dependency_of(module, set(dirs))
            except KeyError:
                out.append(f"{name}: {module} (imported by {', '.join(sorted(files))}) has no "
                           "entry in tests/test_packages.py's MODULE_KEYS")
                continue
            if key is not None:
                needed.setdefault(key, set()).update(files)
        have = declared(pkg_dir / "package.xml")
        for key in sorted(set(needed) - have):
            out.append(f"{name}: imports {key} ({', '.join(sorted(needed[key]))}) but its "
                       "package.xml does not declare it")
        for key in sorted(have - set(needed)):
            out.append(f"{name}: package.xml declares {key}, which nothing of it imports")
        graph[name] = {d for d in have if d in dirs}
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        out.append(f"the package graph has a cycle: {' -> '.join(exc.args[1])}")
    return out


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    """Every package ``start`` depends on, directly or not."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        for dep in graph.get(todo.pop(), ()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def exo_graph() -> dict[str, set[str]]:
    dirs = package_dirs()
    return {name: {d for d in declared(p / "package.xml") if d in dirs}
            for name, p in dirs.items()}


def test_every_package_declares_exactly_what_it_imports():
    assert problems() == []


def test_the_layers_keep_their_places():
    graph = exo_graph()
    assert graph["exo_core"] == set(), "exo_core is the bottom: it depends on no exo package"
    for name in ("exo_fusion", "exo_admittance"):
        assert "exo_drivers" not in reachable(graph, name), f"{name} depends on exo_drivers"
    assert "exo_tools" not in reachable(graph, "exo_sim"), "exo_sim depends on exo_tools"


def _fake_package(src: Path, name: str, imports: str, depends: list[str]) -> None:
    pkg = src / name
    (pkg / name).mkdir(parents=True)
    (pkg / name / "__init__.py").write_text(imports)
    deps = "".join(f"<exec_depend>{d}</exec_depend>" for d in depends)
    (pkg / "package.xml").write_text(f"<package format='3'><name>{name}</name>{deps}"
                                     "<test_depend>python3-pytest</test_depend></package>")


def test_the_check_finds_what_is_wrong(tmp_path):
    """Undeclared, unused and unknown dependencies and a cycle are reported (the
    check can fail)."""
    _fake_package(tmp_path, "exo_a", "import numpy\nimport exo_b\n", ["exo_b", "rclpy"])
    _fake_package(tmp_path, "exo_b", "def f():\n    from exo_a import x\n    import bogus\n",
                  ["exo_a"])
    found = problems(tmp_path)
    assert any("exo_a: imports python3-numpy" in p for p in found)
    assert any("exo_a: package.xml declares rclpy" in p for p in found)
    assert any("exo_b: bogus" in p and "MODULE_KEYS" in p for p in found)
    assert any("cycle" in p for p in found)
    _fake_package(tmp_path / "good", "exo_c", "import os\nimport yaml\n", ["python3-yaml"])
    assert problems(tmp_path / "good") == []


def _loaded(code: str) -> list[str]:
    """The modules of interest a fresh interpreter has loaded after ``code``."""
    probe = (f"{code}\nimport sys\nprint(' '.join(sorted(m for m in sys.modules if m == 'rclpy' "
             "or m.startswith('exo_') and m.endswith(('_node', '.nodes', '.composed')))))")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True, timeout=120)
    return result.stdout.split()


@pytest.mark.parametrize("module", [
    "exo_core.names", "exo_core.topics", "exo_core.params", "exo_core.shutdown",
    "exo_core.contract", "exo_core.files", "exo_core.messages",
    "exo_drivers.joint_can_params", "exo_drivers.ft_sensor_params", "exo_fusion.params",
    "exo_admittance.stages", "exo_bringup.cycle", "exo_bringup.realtime", "exo_sim.trial",
    "exo_sim.operator_twin",
])
def test_pure_modules_load_no_rclpy_and_no_node(module):
    """Tables, validation, the control cycle and the simulation's fast path run without
    the middleware (and so without any node module)."""
    assert _loaded(f"import {module}") == []
