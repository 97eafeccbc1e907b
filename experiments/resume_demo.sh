#!/bin/bash
# Crash safety, shown from the command line: kill -9 an online run mid-way, resume it, and
# compare every recorded array with an uninterrupted run of the same seed.
#   experiments/resume_demo.sh [pre-trained model, default demo_output/source_model.pt] [work folder]
# Planning is extension-limited here (not time-limited) so that runs are deterministic.
set -e
cd "$(dirname "$0")/.."
MODEL=${1:-demo_output/source_model.pt}
R=${2:-/tmp/resume_demo}
[ -f "$MODEL" ] || { echo "resume_demo: no pre-trained model at $MODEL (make demo, or focus-drake pretrain)" >&2; exit 2; }
export DRAKE_ALLOW_NETWORK=meshcat
rm -rf "$R"; mkdir -p "$R"
F="--pretrained $MODEL --scenario source_rope --iterations 2 --episodes-per-iteration 3 --attempts-per-episode 2 --max-actions-per-plan 6 --planner-max-extensions 60 --planner-time-limit-s 120 --mde-epochs-initial 2 --mde-epochs 1 --seed 3 --no-progress"
.venv/bin/focus-drake online --run $R/reference $F > $R/reference.log 2>&1
.venv/bin/focus-drake online --run $R/crashed $F > $R/crashed.log 2>&1 &
PID=$!
while [ "$(ls $R/crashed/episodes 2>/dev/null | wc -l)" -lt 4 ]; do sleep 0.2; done
kill -9 $PID; wait $PID 2>/dev/null || true
echo "killed with kill -9 after $(ls $R/crashed/episodes | wc -l) finished episodes; files: $(ls $R/crashed/data | tr '\n' ' ')"
.venv/bin/focus-drake online --run $R/crashed --resume --no-progress > $R/resume.log 2>&1
tail -1 $R/resume.log
.venv/bin/python - "$R" <<'PY'
import numpy as np, json
from pathlib import Path
import sys
R = Path(sys.argv[1])
a = sorted((R / "reference/data").glob("traj_*.npz")); b = sorted((R / "crashed/data").glob("traj_*.npz"))
assert [p.name for p in a] == [p.name for p in b], "different episode files"
n = 0
for pa, pb in zip(a, b):
    za, zb = np.load(pa), np.load(pb)
    assert set(za.files) == set(zb.files)
    for k in za.files:
        assert np.array_equal(za[k], zb[k], equal_nan=True), (pa.name, k)
    n += len(za["actions"])
ea = [json.loads(p.read_text())["episode"] for p in sorted((R / "crashed/episodes").glob("*.json"))]
print(f"{len(a)} episode files, {n} transitions: every array identical to the uninterrupted run; "
      f"episodes {ea} (no gap, no duplicate)")
PY
