"""Point numba's on-disk cache at a directory keyed by the hash of the compiled sources.

numba's `cache=True` invalidates a function's cache only when ITS file changes; a compiled caller in
another file (the engine's loop inlines controller_step) keeps stale machine code after the callee
changes. Keying the whole cache directory by the content of every module with compiled code avoids
that. Imported first by every package that compiles code (fleet, agents, plant, netem.acoustic).

Import it before numba (a script that imports numba first gets numba's default cache, next to the
sources, with the stale-callee problem above). The small functions of the hot loops are
`@njit(inline="always")`, inlined in numba's IR from their source (measured: one `agent_step`
1.3 us -> 1.0 us).

The project's modules take `njit` from here, not from numba: the first call imports numba's
array-math registry without the BLAS probe it runs at import (`numba.np.arraymath._check_blas`,
which imports `scipy.linalg`: 0.3-0.4 s and ~16 MiB of every process that compiles or loads code,
for a BLAS that no compiled function of the project uses). Nothing is lost: a later `np.dot` or
`@` in compiled code still finds scipy's BLAS when it is compiled (numba imports it then); only
numba's `np.correlate` / `np.convolve` take their plain inner loop instead of BLAS's.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_PACKAGES = ("agents", "plant", "fleet", "netem")


def _configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for f in sorted((_ROOT / pkg).rglob("*.py")):  # the level folders of fleet/ included
            data = f.read_bytes()
            if b"@njit" in data:  # only modules with compiled code
                h.update(f.relative_to(_ROOT).as_posix().encode())
                h.update(data)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fleet-numba"
    os.environ["NUMBA_CACHE_DIR"] = str(base / h.hexdigest()[:16])


_configure()


_BLAS_PROBE = "scipy.linalg.cython_blas"


@functools.cache
def _numba():
    """numba, its array-math registry imported without the import-time BLAS probe (module docstring)."""
    import sys

    if "numba.np.arraymath" not in sys.modules and _BLAS_PROBE not in sys.modules:
        sys.modules[_BLAS_PROBE] = None  # (an import of it raises ImportError: "no BLAS" for the probe)
        try:
            import numba.np.arraymath  # noqa: F401
        finally:
            del sys.modules[_BLAS_PROBE]
    import numba

    return numba


def njit(*args, **kwargs):
    """``numba.njit(*args, **kwargs)``, numba loaded as the module docstring says."""
    return _numba().njit(*args, **kwargs)


@functools.cache
def _no_refcount() -> dict:
    """numba's `_nrt=False` jit option where this numba has it, else {} (the same code, refcounted)."""
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:  # pragma: no cover - another numba layout
        return {}
    return {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}


def __getattr__(name: str) -> dict:
    """NO_REFCOUNT: jit options of the allocation-free hot loops, compiled without numba's reference
    counting. With it, each array a compiled function hands to another costs an atomic increment and
    decrement per call (3-7 ns each here), which in a loop over links or agents costs more than the
    arithmetic. Such a function must allocate nothing, not even through a slice assignment
    ``a[i:j] = b`` (numba may copy the source): loops of scalar assignments instead. Looked up on
    first use (importing numba here would make ``import fleet`` load numpy)."""
    if name == "NO_REFCOUNT":
        return dict(_no_refcount())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
