"""Shared fixtures (keep minimal; others may append)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER_TOML = REPO / "scenarios" / "paper.toml"

_RUNS: dict = {}


@pytest.fixture(scope="session")
def paper_text() -> str:
    """The text of scenarios/paper.toml."""
    return PAPER_TOML.read_text()


@pytest.fixture(scope="session")
def paper_scenario():
    """scenarios/paper.toml, parsed and validated."""
    from fleet.run.scenario import load_scenario

    return load_scenario(PAPER_TOML)


@pytest.fixture(scope="session")
def paper_run(paper_scenario):
    """paper_run(controller, case="nominal", reference=None, t_end=None) -> (RunSpec, SimResult), cached per session.

    Every run records theta; a paper-length run costs ~0.5 s once compiled, so tests share them.
    """
    from fleet.run.engine import simulate
    from fleet.run.scenario import configure

    def get(controller: str, case: str = "nominal", reference: str | None = None, t_end: float | None = None):
        reference = reference or paper_scenario.file.reference
        key = (controller, case, reference, t_end)
        if key not in _RUNS:
            run = configure(paper_scenario, controller=controller, case=case, reference=reference, t_end=t_end)
            _RUNS[key] = (run, simulate(run, record_theta=True))
        return _RUNS[key]

    return get


# ---------------------------------------------------------------------- signal handlers
@pytest.fixture(autouse=True)
def _signal_handlers_as_found():
    """Put back pytest's SIGTERM and SIGINT handlers after each test. A test that runs a node's
    main in-process (``fleet.apps.cli.main(["plant", ...])``) installs that node's StopFlag handlers
    in pytest's own process, and they stay. A SIGTERM to the suite then only set a flag no one reads:
    the suite went on to its next test."""
    import signal

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}  # (a StopFlag's signals)
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


# ---------------------------------------------------------------------- honest skips
#: FLEET_MAX_SKIPS=N (set by scripts/test): the session fails when more than N tests skipped, so
#: a machine that silently skips what it cannot run (no chromium, no CPU, no namespaces) cannot
#: pass for a green run. Every skip reason is printed in the summary (pytest -ra).


def pytest_sessionfinish(session, exitstatus):
    import os

    limit = os.environ.get("FLEET_MAX_SKIPS")
    if limit is None or exitstatus not in (0,):
        return
    tr = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = len(tr.stats.get("skipped", [])) if tr is not None else 0
    if skipped > int(limit):
        if tr is not None:
            tr.ensure_newline()
            tr.write_line(f"FAILED: {skipped} tests skipped, more than FLEET_MAX_SKIPS={limit} "
                          "(see the skip reasons above)", red=True, bold=True)
        session.exitstatus = 1
