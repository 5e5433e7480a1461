from . import _numba_cache as _numba_cache  # noqa: F401  (before numba is imported)

# The public Python API (fleet/apps/api.py, README "Python API"): `from fleet import load_scenario, simulate`.
# Loaded on first use, so that `import fleet` (every node process, every submodule import) stays cheap.
__all__ = ["Scenario", "ScenarioError", "SimulationResult", "load_scenario", "simulate"]


def __getattr__(name: str):
    if name in __all__:
        from fleet.apps import api

        return getattr(api, name)
    raise AttributeError(f"module 'fleet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
