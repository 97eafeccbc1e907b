import os
import sys
from pathlib import Path

import pytest

# Meshcat may serve on localhost; nothing may be downloaded.
os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")

# Helper modules shared by the test folders (tests/support: toy data, synthetic MDE problems)
# are imported by name.
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))


@pytest.fixture(scope="session")
def small_rope_model(tmp_path_factory) -> Path:
    """A small rope dynamics model pre-trained for real (hidden 64x64, 5 epochs) on 3 source_rope
    trajectories of 10 actions (seed 0), which are at ``small_rope_model.parent / "source"``.

    Made once per session: the online, sweep and reliability tests all start runs from it, and
    each module collecting and training its own cost the suite a station build, a collection and
    a pre-training per module. Read it, never write next to it (each test's run goes to its own
    tmp_path)."""
    from source_models import small_source_model

    return small_source_model(tmp_path_factory.mktemp("small_rope_model"), trajectories=3, actions=10,
                              hidden=(64, 64), epochs=5)
