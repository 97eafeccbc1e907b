import os
import sys
from pathlib import Path

# Meshcat may serve on localhost; nothing may be downloaded.
os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")

# Helper modules shared by the test folders (tests/support: toy data, synthetic MDE problems)
# are imported by name.
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))
