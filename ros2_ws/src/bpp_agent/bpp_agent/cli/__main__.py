"""`python -m bpp_agent.cli` runs the bpp command."""

import sys

from bpp_agent.cli.main import main

sys.exit(main())
