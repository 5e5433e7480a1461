"""Point numba's on-disk cache at a directory keyed by the hash of the compiled sources.

numba's `cache=True` invalidates a function's cache only when ITS file changes; a compiled caller in
another file (the engine's loop inlines controller_step) keeps stale machine code after the callee
changes. Keying the whole cache directory by the content of every module with compiled code avoids
that. Imported first by every package that compiles code (fleet, agents, plant, netem.acoustic).

Import it before numba (a script that imports numba first gets numba's default cache, next to the
sources, with the stale-callee problem above). The small functions of the hot loops are
`@njit(inline="always")`, inlined in numba's IR from their source (measured: one `agent_step`
1.3 us -> 1.0 us).
"""

from __future__ import annotations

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
