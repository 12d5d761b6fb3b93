"""tools/check_install.py finds a missing executable in a colcon install tree."""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import REPO


def make_tree(root, executable: bool):
    src = root / "src" / "pkg_a"
    src.mkdir(parents=True)
    (src / "setup.py").write_text(
        "from setuptools import setup\nsetup(name='pkg_a', entry_points={'console_scripts': "
        "['tool_node = pkg_a.tool:main']})\n")
    inst = root / "install" / "pkg_a"
    (inst / "share" / "pkg_a").mkdir(parents=True)
    (inst / "share" / "pkg_a" / "package.xml").write_text("<package/>")
    marker = inst / "share" / "ament_index" / "resource_index" / "packages"
    marker.mkdir(parents=True)
    (marker / "pkg_a").write_text("")
    (inst / "lib" / "pkg_a").mkdir(parents=True)
    if executable:
        exe = inst / "lib" / "pkg_a" / "tool_node"
        exe.write_text("#!/bin/sh\n")
        os.chmod(exe, 0o755)


def check(root):
    return subprocess.run([sys.executable, str(REPO / "tools" / "check_install.py"),
                           str(root / "install"), str(root / "src")],
                          capture_output=True, text=True)


def test_complete_tree_passes(tmp_path):
    make_tree(tmp_path, executable=True)
    result = check(tmp_path)
    assert result.returncode == 0 and "1 executables checked, 0 problems" in result.stdout


def test_missing_executable_fails(tmp_path):
    make_tree(tmp_path, executable=False)
    result = check(tmp_path)
    assert result.returncode == 1 and "executable 'tool_node' missing" in result.stderr


def _fails_until_installed(root, source, installed, problem: str, checked: str) -> None:
    """A source file without its installed copy is a problem; with it the tree passes."""
    source.parent.mkdir(parents=True, exist_ok=True)
    source.write_text("")
    result = check(root)
    assert result.returncode == 1 and problem in result.stderr
    installed.parent.mkdir(parents=True, exist_ok=True)
    installed.write_text("")
    result = check(root)
    assert result.returncode == 0 and checked in result.stdout


def test_missing_launch_file_fails(tmp_path):
    make_tree(tmp_path, executable=True)
    _fails_until_installed(
        tmp_path, tmp_path / "src" / "pkg_a" / "launch" / "arm.launch.py",
        tmp_path / "install" / "pkg_a" / "share" / "pkg_a" / "launch" / "arm.launch.py",
        "launch file 'arm.launch.py' missing", "1 launch files checked")


def test_a_module_that_was_not_installed_fails(tmp_path):
    """A package whose modules did not land in site-packages (exo_sim without its
    ``__init__.py``: find_packages found nothing, and colcon installed no module)."""
    make_tree(tmp_path, executable=True)
    site = tmp_path / "install" / "pkg_a" / "lib" / "python3.11" / "site-packages" / "pkg_a"
    _fails_until_installed(tmp_path, tmp_path / "src" / "pkg_a" / "pkg_a" / "tool.py",
                           site / "tool.py", "module 'tool.py' not installed",
                           "1 modules checked")
