"""Level 5, the applications: the commands people run (``fleet`` and its subcommands, the launcher,
sweeps, the paper's table and figures, reports, multi-host plans, the fork server) and the public
Python API (``fleet.apps.api``, re-exported by ``fleet``). Nothing of the project imports them but
other applications (tests/test_layering.py)."""
