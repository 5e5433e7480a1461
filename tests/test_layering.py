"""The levels of docs/architecture.md, checked on the source: an AST walk over every project module.

Every import counts, including those inside functions (`import x` / `from x import y`, relative ones
resolved, and `importlib.import_module("x")` / `__import__("x")` with a constant name). The rules:

(a) a node (agents/node.py, plant/node.py, netem/node.py, fleet/nodes/record_node.py) imports no
    application module, directly or through the project modules it imports (any import counts);
(b) the numerics (agents/ and plant/ but their nodes, the netem models, the foundation, the shared
    compiled closed-loop pieces) import no zenoh, viser, clock, socket or file-I/O module, and no
    transport, recording, node, viewer or application module of the project;
(c) the foundation (fleet/foundation/) imports nothing of the project but the foundation itself
    (and fleet._numba_cache, which points numba's cache);
(d) plant/ imports nothing of agents/;
(f) the applications' pure models (viewer/state.py, viewer/validate.py) import no zenoh, viser,
    clock, socket or file-I/O module and none of the viewer's wiring or drawing;
(e) no module imports one of a higher level, and the transport and the numerics import nothing of
    each other. A module's level is its folder (`level_of`): fleet/foundation, fleet/transport, the
    numerics (agents/, plant/, netem/ but their nodes and netem/control.py), fleet/run, the nodes
    (fleet/nodes and agents|plant|netem/node.py), the applications (fleet/apps, viewer/,
    netem/control.py).

A violation is reported as ``path:line: imports module (rule)``. An exception needs an entry in
ALLOWED with the reason (none today).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleet", "agents", "plant", "netem", "viewer")

#: the levels of docs/architecture.md, lowest first; a module's level is its folder (`level_of`)
LEVELS = ("foundation", "transport", "numerics", "run", "nodes", "applications")
#: levels side by side: neither imports the other
BESIDE = {("transport", "numerics"), ("numerics", "transport")}
#: the node processes (the recorder is one too)
NODES = ("agents/node.py", "plant/node.py", "netem/node.py", "fleet/nodes/record_node.py")
#: the applications: fleet/apps/, the viewer and `fleet netem set/show`
APPLICATIONS = ("fleet.apps", "viewer", "netem.control")
NETEM_MODELS = ("netem/__init__.py", "netem/link.py", "netem/models.py", "netem/spec.py", "netem/acoustic.py",
                "netem/kernel.py")
#: compiled pieces of one closed-loop sample (engine and nodes): numerics too, though in fleet/run/
SHARED_NUMERICS = ("fleet/run/closedloop.py",)
#: what numerics must not import: the network, the web viewer, the wall clock, files and processes
IO_MODULES = ("zenoh", "viser", "time", "socket", "io", "pathlib", "os", "shutil", "tempfile", "subprocess",
              "threading", "asyncio", "select", "selectors", "signal", "mcap")
#: ... nor the project's transport, recording, nodes, viewer or applications
IO_PROJECT = ("fleet.transport", "fleet.run.recording", "fleet.nodes", "agents.node", "plant.node", "netem.node",
              *APPLICATIONS)
FOUNDATION_MAY_IMPORT = ("fleet._numba_cache", "fleet.foundation")
#: applications' pure models: the viewer's state and input validation (tested without a session)
PURE_MODELS = ("viewer/state.py", "viewer/validate.py")
#: ... which use no network, web server, clock, file or process (a lock is allowed: GUI threads)
PURE_MODEL_FORBIDS = tuple(m for m in IO_MODULES if m != "threading")
#: ... nor the project's sessions, node utilities, router, nodes or the viewer's wiring and drawing
PURE_MODEL_FORBIDS_PROJECT = ("fleet.transport.session", "fleet.transport.nodeutil", "fleet.transport.router",
                              "fleet.nodes", "fleet.apps", "viewer.app", "viewer.gui", "viewer.demo",
                              "viewer.replay", "viewer.scene")


def level_of(rel: str) -> str | None:
    """The level of a project file (path relative to the repository), by its folder; None for the
    package glue that sits outside the levels (fleet/__init__.py re-exports the API lazily,
    fleet/__main__.py is ``python -m fleet``, fleet/_numba_cache.py points numba's cache)."""
    parts = Path(rel).parts
    if parts[0] == "fleet":
        if len(parts) == 2:
            return None
        return {"foundation": "foundation", "transport": "transport", "run": "run", "nodes": "nodes",
                "apps": "applications"}.get(parts[1], "unknown")
    if rel in NODES:
        return "nodes"
    if parts[0] == "viewer" or rel == "netem/control.py":
        return "applications"
    if parts[0] in ("agents", "plant", "netem"):
        return "numerics"
    return "unknown"


def _foundation(rel: str) -> bool:
    return level_of(rel) == "foundation"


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
    return rel in NETEM_MODELS or _foundation(rel) or rel in SHARED_NUMERICS


def _file_of(mod: str) -> str | None:
    """The file (relative path) of a project module or package, None if it is not one."""
    p = ROOT.joinpath(*mod.split("."))
    for f in (p.with_suffix(".py"), p / "__init__.py"):
        if f.is_file():
            return str(f.relative_to(ROOT))
    return None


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
        if _foundation(rel) and _project(mod) and not _under(mod, FOUNDATION_MAY_IMPORT):
            out.append((line, mod, "(c) the foundation imports a project module"))
        if rel.startswith("plant/") and _under(mod, ("agents",)):
            out.append((line, mod, "(d) plant imports agents"))
        if rel in PURE_MODELS and (_under(mod, PURE_MODEL_FORBIDS) or _under(mod, PURE_MODEL_FORBIDS_PROJECT)):
            out.append((line, mod, "(f) a pure model imports a clock/network/I-O or wiring module"))
        target = _file_of(mod) if _project(mod) else None
        mine, theirs = level_of(rel), (level_of(target) if target else None)
        if mine in LEVELS and theirs in LEVELS and (
                LEVELS.index(theirs) > LEVELS.index(mine) or (mine, theirs) in BESIDE):
            out.append((line, mod, f"(e) a {mine} module imports a {theirs} module (above or beside it)"))
    return out


def _sources() -> list[str]:
    return sorted(str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                  if "__pycache__" not in p.parts)


def test_the_named_modules_exist():
    """A renamed module must not switch a rule off silently."""
    files = set(_sources())
    for rel in (*NODES, *NETEM_MODELS, *SHARED_NUMERICS, *PURE_MODELS):
        assert rel in files, f"{rel} is named in tests/test_layering.py but does not exist"
    for mod in (*APPLICATIONS, *FOUNDATION_MAY_IMPORT, *IO_PROJECT):
        assert _is_module(mod), f"{mod} is named in tests/test_layering.py but does not exist"


def test_every_module_sits_on_a_level():
    """Each folder of fleet/ is a level; a module elsewhere in fleet/ (but the package glue) or in a
    folder that is no level would escape rule (e)."""
    off = [rel for rel in _sources() if level_of(rel) == "unknown"]
    assert not off, f"modules on no level (docs/architecture.md): {off}"
    glue = sorted(rel for rel in _sources() if level_of(rel) is None)
    assert glue == ["fleet/__init__.py", "fleet/__main__.py", "fleet/_numba_cache.py"], glue
    for level in ("foundation", "transport", "run", "nodes", "apps"):
        assert list((ROOT / "fleet" / level).glob("*.py")), f"fleet/{level}/ is empty"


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
    node reaches no application module (e.g. a node -> fleet.transport.nodeutil -> fleet.apps.cli)."""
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
        ("agents/node.py", "def main():\n    from fleet.apps.cli import run_spec_from_args\n", "(a)"),
        ("plant/node.py", "import fleet.apps.sweep\n", "(a)"),
        ("netem/node.py", "from fleet.apps import report\n", "(a)"),
        ("fleet/nodes/record_node.py", "def f():\n    from viewer.scene import Scene\n", "(a)"),
        ("fleet/transport/wire.py", "from fleet.run.scenario import Scenario\n", "(e)"),
        ("fleet/run/engine.py", "def f():\n    from fleet.apps import sweep\n", "(e)"),
        ("agents/controllers.py", "from fleet.run.metrics import METRIC_KEYS\n", "(e)"),
        ("fleet/transport/keys.py", "import agents.vectors\n", "(e)"),
        ("viewer/state.py", "def f():\n    import time\n", "(f)"),
        ("viewer/state.py", "from viewer.scene import LinkHealth\n", "(f)"),
        ("viewer/validate.py", "import zenoh\n", "(f)"),
        ("fleet/run/recording.py", "from fleet.nodes.record_node import Recorder\n", "(e)"),
        ("netem/node.py", "import importlib\nimportlib.import_module('fleet.apps.launcher')\n", "(a)"),
        ("agents/estimator.py", "def f():\n    import time\n", "(b)"),
        ("plant/dynamics.py", "from zenoh import Session\n", "(b)"),
        ("netem/models.py", "from pathlib import Path\n", "(b)"),
        ("netem/link.py", "from .control import main\n", "(b)"),
        ("fleet/foundation/kinematics.py", "import viser\n", "(b)"),
        ("agents/controllers.py", "from fleet.transport.session import open_session\n", "(b)"),
        ("fleet/foundation/reference.py", "from fleet.run.scenario import ScenarioError\n", "(c)"),
        ("fleet/foundation/formation.py", "def f():\n    import agents.regressor\n", "(c)"),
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
        ("agents/node.py", "import time\nimport zenoh\nfrom fleet.run.runspec import run_spec_from_args\n"),
        ("fleet/foundation/kinematics.py", "from fleet import _numba_cache\nimport numpy as np\nfrom numba import njit\n"),
        ("netem/kernel.py", "from .link import _STREAMS\nimport math\n"),
        ("plant/integrate.py", "from fleet.foundation.kinematics import eta_dot\n"),
        ("fleet/apps/cli.py", "import time\nfrom fleet.apps.sweep import _is_interrupt\n"),
        ("fleet/run/engine.py", "from agents.controllers import agent_step\nfrom fleet.foundation import formation\n"),
        ("fleet/apps/sweep/tasks.py", "from fleet.run.engine import simulate\nfrom fleet.transport import wire\n"),
        ("fleet/nodes/record_node.py", "from fleet.run.recording import Writer\nfrom fleet.transport import keys\n"),
    ],
)
def test_an_allowed_import_passes(rel, source):
    assert violations_of(rel, imports_of(source, rel)) == []
