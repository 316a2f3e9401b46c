"""The architecture, checked on the source (AST): one-way layers, no import cycle, no private names across
modules, immutable things built once.

Layers, bottom first (docs/architecture.md): the base utilities (errors, validation, file input and
output), ``mechanism`` (Pinocchio maths, no files, no ``Robot``), ``robot`` (formats -> descriptions),
``kinematics``, then ``learn`` and ``pmp`` side by side (PMP depends on the body-schema protocol, never on
learning), ``calibration``, ``bus`` (knows nothing of learning), ``sim`` (MuJoCo), the tools above them
(``importer``, ``viewer``, ``paper``, ``demo``), ``sweep`` (studies of the tools' tasks), ``codegen`` (generated C)
and ``cli`` at the top.
A module may import its own layer and the layers this table allows; the package face ``pkpmp/__init__.py``
imports nothing eagerly but the errors and the version.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pkpmp"

BASE = {"errors", "version", "validation", "inputs", "outputs"}
#: layer -> the layers it may import (besides itself and the base)
ALLOWED: dict[str, set[str]] = {
    "base": set(),
    "mechanism": set(),
    "robot": {"mechanism"},
    "kinematics": {"mechanism", "robot"},
    "learn": {"mechanism", "robot", "kinematics"},
    "pmp": {"mechanism", "robot", "kinematics"},
    "calibration": {"mechanism", "robot", "kinematics", "learn"},
    "bus": {"mechanism", "robot", "kinematics", "pmp", "sim", "codegen"},  # the closed loop can run a C export
    "importer": {"mechanism", "robot", "kinematics"},
    "workspace": {"mechanism", "robot", "kinematics"},
    "sim": {"mechanism", "robot", "kinematics"},
    "viewer": {"mechanism", "robot", "kinematics", "pmp"},
    "paper": {"mechanism", "robot", "kinematics", "pmp"},
    "demo": {"mechanism", "robot", "kinematics", "learn", "pmp", "bus", "viewer", "sim"},
    "schemas": {"mechanism", "robot", "kinematics", "learn", "calibration"},
    "sweep": {"mechanism", "robot", "kinematics", "learn", "pmp", "calibration", "workspace", "paper", "schemas"},
    "codegen": {"mechanism", "robot", "kinematics", "learn", "pmp"},
    "cli": {
        "mechanism",
        "robot",
        "kinematics",
        "learn",
        "pmp",
        "calibration",
        "bus",
        "importer",
        "workspace",
        "sim",
        "viewer",
        "paper",
        "demo",
        "sweep",
        "codegen",
        "schemas",
    },  # fmt: skip
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()
TREES = {m: ast.parse(p.read_text(), str(p)) for m, p in MODULES.items()}


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "face"
    return "base" if parts[1] in BASE else parts[1]


def _owner(name: str) -> str | None:
    """The pkpmp module a dotted name is, or is in (``pkpmp.robot.loader.load_robot`` -> ``pkpmp.robot.loader``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(module: str) -> list[tuple[str, str, int]]:
    """``(imported module, imported name or "", line)`` of every import statement of ``module`` (module level
    and inside functions)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    typing_only = {id(n) for node in ast.walk(TREES[module]) if _is_type_checking_block(node) for n in ast.walk(node)}
    for node in ast.walk(TREES[module]):
        if id(node) in typing_only:  # ``if TYPE_CHECKING:`` imports never run
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("pkpmp") and (owner := _owner(a.name)):
                    out.append((owner, "", node.lineno))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if not base.startswith("pkpmp"):
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in MODULES:  # a submodule
                    out.append((full, "", node.lineno))
                elif owner := _owner(base):
                    out.append((owner, a.name, node.lineno))
    return out


GRAPH = {m: {target for target, _, _ in _imports(m) if target != m} for m in MODULES}


def test_the_import_graph_has_no_cycle():
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n) :] + [n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m)


def test_imports_go_down_the_layers():
    wrong = []
    for m in sorted(MODULES):
        layer = _layer(m)
        if layer == "face":
            continue
        allowed = ALLOWED[layer] | {layer, "base"}
        for target, _, line in _imports(m):
            if _layer(target) == "face" or _layer(target) not in allowed:
                wrong.append(f"{MODULES[m].relative_to(PACKAGE.parent)}:{line} ({layer}) imports {target}")
    assert not wrong, "imports that climb a layer:\n" + "\n".join(wrong)


def test_the_mechanism_layer_knows_no_robot_and_robot_no_kinematics():
    for m in MODULES:
        targets = {_layer(t) for t in GRAPH[m]}
        if _layer(m) == "mechanism":
            assert targets <= {"mechanism", "base"}, (m, targets)
        if _layer(m) == "robot":
            forbidden = {"kinematics", "learn", "pmp", "bus", "calibration", "viewer", "cli", "importer", "demo"}
            assert not targets & forbidden, (m, targets & forbidden)


def test_no_private_name_is_imported_from_another_module():
    wrong = [
        f"{MODULES[m].relative_to(PACKAGE.parent)}:{line} imports {name} from {target}"
        for m in sorted(MODULES)
        for target, name, line in _imports(m)
        if name.startswith("_") and not name.startswith("__") and target != m
    ]
    assert not wrong, "\n".join(wrong)


def _is_dataclass(cls: ast.ClassDef) -> bool:
    for d in cls.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (isinstance(f, ast.Name) and f.id == "dataclass") or (
            isinstance(f, ast.Attribute) and f.attr == "dataclass"
        ):
            return True
    return False


def test_object_setattr_only_in_a_dataclass_post_init():
    allowed: set[int] = set()
    calls: list[tuple[str, ast.Call]] = []
    for m, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and _is_dataclass(node):
                for fn in node.body:
                    if isinstance(fn, ast.FunctionDef) and fn.name == "__post_init__":
                        allowed |= {id(n) for n in ast.walk(fn)}
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "__setattr__"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "object"
            ):
                calls.append((m, node))
    wrong = [f"{MODULES[m].relative_to(PACKAGE.parent)}:{c.lineno}" for m, c in calls if id(c) not in allowed]
    assert not wrong, "object.__setattr__ outside a dataclass's __post_init__: " + ", ".join(wrong)


def test_the_package_face_imports_nothing_heavy():
    """``import pkpmp`` stays light: the public names are PEP 562 lazy attributes."""
    face = {t for t in GRAPH["pkpmp"]}
    assert face <= {"pkpmp.errors", "pkpmp.version"}, face


def test_the_checks_see_the_layers():
    """The walker itself: it finds the imports the layers are known to have (a test that cannot fail is none)."""
    assert "pkpmp.mechanism.mechanism" in GRAPH["pkpmp.robot.description"]
    assert "pkpmp.robot.description" in GRAPH["pkpmp.kinematics.closed_form"]
    assert any(name == "Robot" for _, name, _ in _imports("pkpmp.kinematics.closed_form"))
    assert _layer("pkpmp.errors") == "base" and _layer("pkpmp.robot.block") == "robot"
