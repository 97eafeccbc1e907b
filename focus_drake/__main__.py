"""``python -m focus_drake VERB ...``: the same command line as ``focus-drake`` (focus_drake.cli)."""

import sys

from focus_drake.cli import main

sys.exit(main())
