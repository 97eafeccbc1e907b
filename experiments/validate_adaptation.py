"""Paper Fig. 3 / Fig. 7: offline validation of FOCUS against AllData and LowInitialError.

A thin wrapper of ``focus-drake validate`` (the logic is in ``focus_drake.runs.validation``); it takes
the same arguments, e.g.::

    python experiments/validate_adaptation.py --small
    python experiments/validate_adaptation.py --out runs/validate_full
"""

import sys

from focus_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["validate", *sys.argv[1:]]))
