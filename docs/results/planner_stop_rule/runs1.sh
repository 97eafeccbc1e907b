cd "$(git rev-parse --show-toplevel)"
OLD="rule=in_a_row,time_limit=5,closest_node=with_root"
OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/planner_stop_rule.py \
  --run old_nomde:mde=none,$OLD --run new_nomde:mde=none,time_limit=600 \
  --run old_reject:mde=reject_all,$OLD --run new_reject:mde=reject_all,time_limit=600 \
  --run old_focus:mde=focus_it7,$OLD --run new_focus:mde=focus_it7,time_limit=600 \
  --run old_phic:mde=phi_const_it7,$OLD --run new_phic:mde=phi_const_it7,time_limit=600
echo exit $?
