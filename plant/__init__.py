from fleet import _numba_cache as _numba_cache  # noqa: F401  (before numba is imported)
