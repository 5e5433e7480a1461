"""`python -m fleet.apps.sweep` = `fleet sweep`."""

import sys

from fleet.apps.sweep import main

sys.exit(main())
