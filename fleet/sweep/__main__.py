"""`python -m fleet.sweep` = `fleet sweep`."""

import sys

from fleet.sweep import main

sys.exit(main())
