"""`python -m sim_backend serve`: see sim_backend.hil."""

import sys

from sim_backend.hil import main

sys.exit(main())
