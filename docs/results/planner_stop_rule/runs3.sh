cd "$(git rev-parse --show-toplevel)"
N="time_limit=600"
OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/planner_stop_rule.py \
  --run k1_phic:mde=phi_const_it7,candidates=1,$N \
  --run k1_focus:mde=focus_it7,candidates=1,$N \
  --run k1steps50_nomde:mde=none,candidates=1,max_steps=50,$N \
  --run k1steps50_phic:mde=phi_const_it7,candidates=1,max_steps=50,$N \
  --run k1_reject:mde=reject_all,candidates=1,$N
echo exit $?
