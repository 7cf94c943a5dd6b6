"""``python -m onboard.cli``: the ``riverine`` command."""

import sys

from onboard.cli.main import main

sys.exit(main())
