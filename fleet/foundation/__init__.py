"""Level 1, the foundation: the vocabulary every package shares (kinematics, reference trajectories,
the formation, the plant's parameterisation, named packed vectors). Pure functions, numpy and numba
only; imports nothing of the project but the foundation and ``fleet._numba_cache`` (docs/architecture.md, checked by
tests/test_layering.py)."""
