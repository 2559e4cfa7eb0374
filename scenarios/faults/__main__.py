"""``python -m scenarios.faults``: see ``scenarios.faults.campaign``."""

import sys

from scenarios.faults.campaign import main

if __name__ == "__main__":
    sys.exit(main())
