"""``python -m onboard.sim ...`` is ``riverine sim ...``."""

import sys

from onboard.cli.main import main

sys.exit(main(["sim", *sys.argv[1:]]))
