"""``python -m fleet ...`` is the ``fleet`` command (fleet/apps/cli.py)."""

from fleet.apps.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
