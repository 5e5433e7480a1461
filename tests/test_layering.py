"""The levels of docs/architecture.md, checked on the source: an AST walk over every project module.

Every import counts, including those inside functions (`import x` / `from x import y`, relative ones
resolved, and `importlib.import_module("x")` / `__import__("x")` with a constant name). The rules:

(a) a node (agents/node.py, plant/node.py, netem/node.py, fleet/record_node.py) imports no
    application module, directly or through the project modules it imports (any import counts);
(b) the numerics (agents/ and plant/ but their nodes, the netem models, the foundation, the shared
    compiled closed-loop pieces) import no zenoh, viser, clock, socket or file-I/O module, and no
    transport, recording, node, viewer or application module of the project;
(c) the foundation (fleet/kinematics.py, reference.py, formation.py, regression.py) imports nothing
    of the project (fleet._numba_cache, which points numba's cache, aside);
(d) plant/ imports nothing of agents/.

A violation is reported as ``path:line: imports module (rule)``. An exception needs an entry in
ALLOWED with the reason (none today).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleet", "agents", "plant", "netem", "viewer")

#: the node processes (the recorder is one too)
NODES = ("agents/node.py", "plant/node.py", "netem/node.py", "fleet/record_node.py")
APPLICATIONS = ("fleet.cli", "fleet.launcher", "fleet.sweep", "fleet.paper", "fleet.figures", "fleet.report")
FOUNDATION = ("fleet/kinematics.py", "fleet/reference.py", "fleet/formation.py", "fleet/regression.py")
NETEM_MODELS = ("netem/__init__.py", "netem/link.py", "netem/models.py", "netem/spec.py", "netem/acoustic.py",
                "netem/kernel.py")
#: compiled pieces of one closed-loop sample (engine and nodes): numerics too
SHARED_NUMERICS = ("fleet/closedloop.py",)
#: what numerics must not import: the network, the web viewer, the wall clock, files and processes
IO_MODULES = ("zenoh", "viser", "time", "socket", "io", "pathlib", "os", "shutil", "tempfile", "subprocess",
              "threading", "asyncio", "select", "selectors", "signal", "mcap")
#: ... nor the project's transport, recording, nodes, viewer or applications
IO_PROJECT = ("fleet.session", "fleet.router", "fleet.nodeutil", "fleet.wire", "fleet.keys", "fleet.recording",
              "fleet.record_node", "fleet.hosts", "viewer", "agents.node", "plant.node", "netem.node",
              "netem.control", *APPLICATIONS)
FOUNDATION_MAY_IMPORT = ("fleet._numba_cache",)

#: (file, imported module) -> why it is allowed for now. An entry no longer needed fails the test.
ALLOWED: dict[tuple[str, str], str] = {}


def _is_module(name: str) -> bool:
    """Whether `name` (dotted) is a module or package of this project."""
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _package_of(rel: str) -> str:
    """The dotted package a file (relative path) belongs to: 'netem/link.py' -> 'netem'."""
    parts = Path(rel).with_suffix("").parts
    return ".".join(parts[:-1])


def imports_of(source: str, rel: str) -> list[tuple[int, str]]:
    """Every (line, dotted module) `rel`'s source imports, anywhere in it (functions included).

    ``from M import n`` counts as M.n when that is a project module, else as M."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source, filename=rel)):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(rel).split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((node.lineno, sub if a.name != "*" and _is_module(sub) else mod))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else "")
            if name in ("import_module", "__import__"):
                out.append((node.lineno, node.args[0].value))
    return list(dict.fromkeys(out))  # `from m import a, b`: m once


def _under(mod: str, roots) -> bool:
    return any(mod == r or mod.startswith(r + ".") for r in roots)


def _project(mod: str) -> bool:
    return _under(mod, PACKAGES)


def _numerics(rel: str) -> bool:
    top = rel.split("/")[0]
    if top in ("agents", "plant"):
        return not rel.endswith("/node.py")
    return rel in NETEM_MODELS or rel in FOUNDATION or rel in SHARED_NUMERICS


def violations_of(rel: str, imports: list[tuple[int, str]]) -> list[tuple[int, str, str]]:
    """(line, module, rule) for every import of file `rel` that breaks a rule (ALLOWED not applied)."""
    out = []
    for line, mod in imports:
        if rel in NODES and _under(mod, APPLICATIONS):
            out.append((line, mod, "(a) a node imports an application module"))
        if _numerics(rel) and _under(mod, IO_MODULES):
            out.append((line, mod, "(b) numerics import a clock/network/I-O module"))
        if _numerics(rel) and _under(mod, IO_PROJECT):
            out.append((line, mod, "(b) numerics import a transport/node/viewer/application module"))
        if rel in FOUNDATION and _project(mod) and not _under(mod, FOUNDATION_MAY_IMPORT):
            out.append((line, mod, "(c) the foundation imports a project module"))
        if rel.startswith("plant/") and _under(mod, ("agents",)):
            out.append((line, mod, "(d) plant imports agents"))
    return out


def _sources() -> list[str]:
    return sorted(str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                  if "__pycache__" not in p.parts)


def test_the_named_modules_exist():
    """A renamed module must not switch a rule off silently."""
    files = set(_sources())
    for rel in (*NODES, *FOUNDATION, *NETEM_MODELS, *SHARED_NUMERICS):
        assert rel in files, f"{rel} is named in tests/test_layering.py but does not exist"
    for mod in (*APPLICATIONS, *FOUNDATION_MAY_IMPORT):
        assert _is_module(mod), f"{mod} is named in tests/test_layering.py but does not exist"


def test_layering():
    found, used = [], set()
    for rel in _sources():
        for line, mod, rule in violations_of(rel, imports_of((ROOT / rel).read_text(), rel)):
            if (rel, mod) in ALLOWED:
                used.add((rel, mod))
                continue
            found.append(f"{rel}:{line}: imports {mod}  {rule}")
    stale = [f"{rel}: {mod}" for rel, mod in ALLOWED if (rel, mod) not in used]
    assert not found, "layering violations (docs/architecture.md):\n" + "\n".join(found)
    assert not stale, "ALLOWED entries no longer needed (remove them):\n" + "\n".join(stale)


def _module_name(rel: str) -> str:
    parts = Path(rel).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_nodes_reach_no_application_module():
    """Rule (a) through other modules: the import graph (every import, in functions too) from a
    node reaches no application module (e.g. a node -> fleet.nodeutil -> fleet.cli)."""
    graph: dict[str, list[tuple[str, str]]] = {}
    for rel in _sources():
        graph[_module_name(rel)] = [(mod, f"{rel}:{line}") for line, mod in imports_of((ROOT / rel).read_text(), rel)
                                    if _project(mod)]
    found = []
    for node in NODES:
        start = _module_name(node)
        via: dict[str, tuple[str, str] | None] = {start: None}
        todo = [start]
        while todo:
            m = todo.pop()
            for dep, where in graph.get(m, []):
                if dep not in via:
                    via[dep] = (m, where)
                    todo.append(dep)
        for mod in via:
            if _under(mod, APPLICATIONS) and (node, mod) not in ALLOWED:
                chain, m = [], mod
                while via[m] is not None:
                    parent, where = via[m]
                    chain.append(f"{where}: imports {m}")
                    m = parent
                found.append(f"{node} reaches {mod}: " + " <- ".join(chain))
    assert not found, "nodes importing application modules through others:\n" + "\n".join(found)


@pytest.mark.parametrize(
    ("rel", "source", "rule"),
    [
        ("agents/node.py", "def main():\n    from fleet.cli import run_spec_from_args\n", "(a)"),
        ("plant/node.py", "import fleet.sweep\n", "(a)"),
        ("netem/node.py", "from fleet import report\n", "(a)"),
        ("netem/node.py", "import importlib\nimportlib.import_module('fleet.launcher')\n", "(a)"),
        ("agents/estimator.py", "def f():\n    import time\n", "(b)"),
        ("plant/dynamics.py", "from zenoh import Session\n", "(b)"),
        ("netem/models.py", "from pathlib import Path\n", "(b)"),
        ("netem/link.py", "from .control import main\n", "(b)"),
        ("fleet/kinematics.py", "import viser\n", "(b)"),
        ("agents/controllers.py", "from fleet.session import open_session\n", "(b)"),
        ("fleet/reference.py", "from fleet.scenario import ScenarioError\n", "(c)"),
        ("fleet/formation.py", "def f():\n    import agents.regressor\n", "(c)"),
        ("plant/params.py", "from agents.regressor import theta_from_model\n", "(d)"),
    ],
)
def test_a_bad_import_is_caught(rel, source, rule):
    """The rules catch what they name (in functions, relative, importlib), with the line."""
    v = violations_of(rel, imports_of(source, rel))
    assert any(r.startswith(rule) for _, _, r in v), v
    assert all(line == source.count("\n") for line, _, _ in v), v


@pytest.mark.parametrize(
    ("rel", "source"),
    [
        ("agents/node.py", "import time\nimport zenoh\nfrom fleet.runspec import run_spec_from_args\n"),
        ("fleet/kinematics.py", "from fleet import _numba_cache\nimport numpy as np\nfrom numba import njit\n"),
        ("netem/kernel.py", "from .link import _STREAMS\nimport math\n"),
        ("plant/integrate.py", "from fleet.kinematics import eta_dot\n"),
        ("fleet/cli.py", "import time\nfrom fleet.sweep import _is_interrupt\n"),
    ],
)
def test_an_allowed_import_passes(rel, source):
    assert violations_of(rel, imports_of(source, rel)) == []
