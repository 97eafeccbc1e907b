"""Water timing pilot (issue 26; allowed by the pre-registration on seed 91, disclosed): the v3
water FOCUS run's settings with 3 iterations, then 4 evaluation episodes after iteration 2.
Run from the frozen study checkout."""
import json, sys, time
from dataclasses import asdict, replace
from pathlib import Path

sys.path.insert(0, "experiments")
import online_study as s
from focus_drake.runs.online import OnlineConfig
from focus_drake.runs.sweep import run_one

jobs = [j for j in s.study_jobs_v3(Path("/work/study/pilot_water/root"), ("water",)) if j["method"] == "focus"]
cfg = replace(OnlineConfig(**jobs[0]["config"]), seed=91, iterations=3).validate()
run_dir = "/work/study/pilot_water/focus_seed91"
t0 = time.time()
run_one(run_dir, asdict(cfg), 4, cfg.planner_time_limit_s, [2])
print(json.dumps({"seconds": round(time.time() - t0, 1)}))
