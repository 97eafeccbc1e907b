cd "$(git rev-parse --show-toplevel)"
N="time_limit=600"
OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/planner_stop_rule.py \
  --run hyb_phic:mde=phi_const_it7,random_candidates=1,$N \
  --run hyb_focus:mde=focus_it7,random_candidates=1,$N \
  --run hyb_nomde:mde=none,random_candidates=1,$N \
  --run hyb_reject:mde=reject_all,random_candidates=1,$N
echo exit $?
