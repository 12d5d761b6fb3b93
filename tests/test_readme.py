"""The README and docs/ are true: the generated tables are the code's, the graph's contract
(``exo_core.contract``) is what the nodes create, every relative link resolves, every
command in a code block exists, and no user-facing text names a tracker issue."""

from __future__ import annotations

import ast
import glob
import importlib.util
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from conftest import REPO
from exo_core import contract, topics

README = REPO / "README.md"
DOCS = REPO / "docs"
PAGES = [README, *sorted(DOCS.rglob("*.md"))]
SRC = REPO / "src"

#: Each contract node, the module and class that make it.
NODE_CLASSES = {
    contract.ft_node(contract.SENSOR): ("exo_drivers/exo_drivers/ft_sensor_node.py",
                                        "FtSensorNode"),
    "joint_can": ("exo_drivers/exo_drivers/joint_can_node.py", "JointCanNode"),
    "fusion": ("exo_fusion/exo_fusion/fusion_node.py", "FusionNode"),
    "admittance": ("exo_admittance/exo_admittance/nodes.py", "AdmittanceNode"),
    "pd_bridge": ("exo_admittance/exo_admittance/nodes.py", "PdBridgeNode"),
}


def _generator() -> Any:
    spec = importlib.util.spec_from_file_location("parameter_docs",
                                                  REPO / "tools" / "parameter_docs.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def generator() -> Any:
    return _generator()


# ------------------------------------------------------------------ generated tables

def test_the_readme_tables_are_the_generators_rendering(generator):
    """Run ``python tools/parameter_docs.py`` after changing a node, a topic or a
    parameter table."""
    text = README.read_text(encoding="utf-8")
    assert set(generator.blocks_of(text)) == {"nodes", "topics", "parameters"}
    assert generator.blocks_of(text) == generator.readme_blocks()
    assert generator.stale() == []


def test_the_check_mode_passes():
    result = subprocess.run([sys.executable, str(REPO / "tools" / "parameter_docs.py"),
                             "--check"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_an_edited_cell_or_a_lost_marker_is_found(generator, tmp_path):
    """The check can fail: a hand edit inside a block, a block without its markers."""
    text = README.read_text(encoding="utf-8")
    readme = tmp_path / "README.md"
    cell = "| `admittance/reference` | sensor_msgs/JointState | reliable, last 1 |"
    assert cell in text
    readme.write_text(text.replace(cell, cell.replace("last 1", "last 10")), encoding="utf-8")
    problems = generator.stale(readme=readme)
    assert len(problems) == 1 and "'topics'" in problems[0]
    # splice() puts the rendering back, and leaves the hand-written text alone.
    assert generator.splice(readme.read_text(encoding="utf-8"),
                            generator.readme_blocks()) == text
    readme.write_text(text.replace("<!-- END GENERATED: nodes -->", ""), encoding="utf-8")
    assert any("no generated block 'nodes'" in p for p in generator.stale(readme=readme))
    with pytest.raises(ValueError, match="README blocks"):
        generator.splice(readme.read_text(encoding="utf-8"), generator.readme_blocks())


def test_the_contract_loads_no_rclpy():
    probe = ("import sys, exo_core.contract\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] in "
             "('rclpy', 'rcl_interfaces', 'numpy')))")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True, timeout=60)
    assert "rclpy" not in result.stdout and "rcl_interfaces" not in result.stdout


def test_the_contracts_topics_are_its_nodes_topics(generator):
    rows = generator.topic_rows()  # raises on a type or QoS conflict, or a TOPICS mismatch
    assert [r["topic"] for r in rows] == list(contract.TOPICS)
    assert all(r["publishers"] for r in rows), "a topic nobody in the arm publishes"


# ------------------------------------------------------------------ the contract = the code

def _imports(tree: ast.Module) -> dict[str, str]:
    """Names imported from ``<pkg>.msg`` / ``<pkg>.srv``: name -> ``pkg/msg/Name``."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and \
                node.module.endswith((".msg", ".srv")):
            package, kind = node.module.split(".")
            for alias in node.names:
                out[alias.asname or alias.name] = f"{package}/{kind}/{alias.name}"
    return out


def _topic(expr: ast.expr) -> str:
    """``topics.X``, ``topics.wrench(s)``, ``"~/reset"``: the name (``<sensor>`` for s)."""
    if isinstance(expr, ast.Constant) and isinstance(expr.value, str):
        return expr.value
    if isinstance(expr, ast.Attribute) and isinstance(expr.value, ast.Name) \
            and expr.value.id == "topics":
        return getattr(topics, expr.attr)
    if isinstance(expr, ast.Call) and isinstance(expr.func, ast.Attribute) \
            and isinstance(expr.func.value, ast.Name) and expr.func.value.id == "topics":
        return getattr(topics, expr.func.attr)(contract.SENSOR)
    raise AssertionError(f"a topic the test cannot read: {ast.unparse(expr)}")


def _qos(expr: ast.expr) -> topics.Qos:
    """``qos(topics.X)``: the profile."""
    assert isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name) \
        and expr.func.id == "qos", f"a QoS the test cannot read: {ast.unparse(expr)}"
    return getattr(topics, expr.args[0].attr)


def _per_process_only(test: ast.expr) -> bool:
    """``if not composed:`` / ``if not self.composed:``."""
    return (isinstance(test, ast.UnaryOp) and isinstance(test.op, ast.Not)
            and ast.unparse(test.operand) in ("composed", "self.composed"))


def _endpoints(path: Path, class_name: str) -> dict[str, list[tuple]]:
    """Every ``create_publisher`` / ``create_subscription`` / ``create_service`` in the
    class: (topic, type, qos, also composed) and (service, type)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    types = _imports(tree)
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == class_name)
    found: dict[str, list[tuple]] = {"pub": [], "sub": [], "srv": []}

    def visit(node: ast.AST, composed: bool) -> None:
        if isinstance(node, ast.If) and _per_process_only(node.test):
            for child in node.body:
                visit(child, False)
            for child in node.orelse:
                visit(child, composed)
            return
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            kind = {"create_publisher": "pub", "create_subscription": "sub",
                    "create_service": "srv"}.get(node.func.attr)
            if kind is not None:
                msg, name = types[node.args[0].id], _topic(node.args[1])
                if kind == "srv":
                    found[kind].append((name, msg))
                else:
                    q = _qos(node.args[2] if kind == "pub" else node.args[3])
                    found[kind].append((name, msg, q, composed))
        for child in ast.iter_child_nodes(node):
            visit(child, composed)

    visit(cls, True)
    return found


def _key(items: list[tuple]) -> list[tuple]:
    return sorted(items, key=repr)


@pytest.mark.parametrize("name", list(contract.NODES))
def test_the_contract_is_what_the_node_creates(name):
    """Publishers, subscriptions (and whether the composed arm keeps them), services:
    topic, message type and QoS as the node's source creates them."""
    path, class_name = NODE_CLASSES[name]
    found = _endpoints(SRC / path, class_name)
    node = contract.NODES[name]
    assert _key(found["pub"]) == _key(
        [(e.topic, e.type, e.qos, e.composed) for e in node.publishes])
    assert _key(found["sub"]) == _key(
        [(e.topic, e.type, e.qos, e.composed) for e in node.subscribes])
    assert _key(found["srv"]) == _key([(s.name, s.type) for s in node.services])


def test_the_node_names_and_executables_are_the_codes():
    from exo_bringup.launch_plan import COMPOSED, CONTROL_NODES

    assert contract.COMPOSED == COMPOSED
    assert [(p, e, n) for p, e, n in CONTROL_NODES] == [
        (c.package, c.executable, n) for n, c in contract.NODES.items()
        if n != contract.ft_node(contract.SENSOR)]
    for name, node in contract.NODES.items():
        source = (SRC / NODE_CLASSES[name][0]).read_text(encoding="utf-8")
        if name.startswith("ft_"):
            assert "ft_node(sensor)" in source
        else:
            assert f'super().__init__("{name}"' in source
    for package, executable in [(c.package, c.executable) for c in contract.NODES.values()] \
            + [contract.COMPOSED]:
        setup = (SRC / package / "setup.py").read_text(encoding="utf-8")
        assert f"'{executable} = " in setup, f"{package} has no console script {executable}"


# ------------------------------------------------------------------ links, commands, words

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = heading.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {_slug(m[1]) for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page):
    bad = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):
            continue  # https:, mailto:
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            bad.append(f"{target}: no {resolved}")
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            bad.append(f"{target}: no heading #{anchor}")
    assert bad == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_tracker_issue_numbers(page):
    text = page.read_text(encoding="utf-8")
    assert re.findall(r"issue[\s-]*#?\d+|#\d+\b(?!\.)", text, flags=re.I) == []


def _commands(page: Path) -> list[str]:
    """The command lines of the page's ``sh`` code blocks (continuations joined)."""
    lines = []
    for block in re.findall(r"^```sh\n(.*?)^```", page.read_text(encoding="utf-8"),
                            flags=re.S | re.M):
        lines += block.replace("\\\n", " ").splitlines()
    return [line.strip() for line in lines if line.strip()]


def _check(command: str, parser: Any) -> str | None:
    """Why ``command`` would not run here as written (None: it would, as far as checked)."""
    words = shlex.split(command, comments=True)
    while words and re.match(r"\w+=", words[0]):
        words.pop(0)  # VAR=value prefixes
    if not words:
        return None
    for word in words:
        path = word.split(":=", 1)[-1].replace("$PWD/", "")
        if re.match(r"(config|tests|bench|tools|docker|src)/", path) and \
                not glob.glob(str(REPO / path)):
            return f"no {path}"
    exe, args = words[0], words[1:]
    if exe.endswith("bin/exo") or exe == "exo":
        try:
            parser.parse_args(args)
        except SystemExit:
            return "exo refuses these arguments"
    elif exe == "make":
        targets = re.search(r"^\.PHONY: (.*)$", (REPO / "Makefile").read_text(), re.M)[1]
        if args[0] not in targets.split():
            return f"no make target {args[0]}"
    elif exe == "ros2" and args[0] == "run":
        setup = SRC / args[1] / "setup.py"
        if not setup.is_file() or f"'{args[2]} = " not in setup.read_text():
            return f"no executable {args[2]} in {args[1]}"
    elif exe == "ros2" and args[0] == "launch":
        launch = SRC / args[1] / "launch" / args[2]
        if not launch.is_file():
            return f"no {launch}"
        declared = launch.read_text()
        for arg in (a.split(":=")[0] for a in args[3:] if ":=" in a):
            if f"DeclareLaunchArgument('{arg}'" not in declared:
                return f"{args[2]} declares no argument {arg}"
    return None


def test_the_commands_in_code_blocks_exist():
    """exo subcommands and options (exo's own parser), make targets, ros2 run
    executables, launch files and their arguments, and the repository paths they name."""
    from exo_tools.cli import build_parser

    parser = build_parser()
    bad = [f"{page.relative_to(REPO)}: {cmd}: {why}" for page in PAGES
           for cmd in _commands(page) if (why := _check(cmd, parser))]
    assert bad == []
    assert len([c for page in PAGES for c in _commands(page)]) >= 30  # the check ran


def test_the_exo_subcommands_named_in_the_text_exist():
    from exo_tools.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    named = {m for page in PAGES
             for m in re.findall(r"`(?:\.venv/bin/)?exo (\w+)", page.read_text(encoding="utf-8"))}
    assert named and named <= set(sub.choices)
