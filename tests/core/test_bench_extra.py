"""The benchmarks' optional OMPL baseline is pinned once: pyproject's `bench` extra, and the
Makefile's `bench` target and benchmarks/planner_speed.py's install hint say the same."""

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_ompl_pin_is_the_same_everywhere():
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["bench"]
    assert extra == ["ompl==2.0.1"]
    make = re.search(r"^BENCH_EXTRA := (\S+)$", (ROOT / "Makefile").read_text(), re.M)
    bench = re.search(r'^OMPL_PIN = "([^"]+)"', (ROOT / "benchmarks/planner_speed.py").read_text(),
                      re.M)
    assert make and bench
    assert [make.group(1)] == extra == [bench.group(1)]
