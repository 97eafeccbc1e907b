"""Paper Sec. V-B on the plant-watering domain: the FOCUS online loop (and its baselines) in
the target watering scene.

A thin wrapper of ``focus-drake online`` that fills in the watering settings
(``focus_drake.domains.water.WATER_DEFAULTS``): scenario ``target_watering``, phi 5j+3, 27
episodes per iteration, up to 3000 RRT extensions or 120 s per plan; gamma 0.10 and d_max 0.07
are the water domain's own. Any ``focus-drake online`` flag given overrides them, e.g.::

    focus-drake pretrain --data runs/water/data/source --out runs/water/source_model.pt \\
        --epochs 100 --hidden 128,128,128
    python experiments/water_online.py --run runs/water/online_focus_s0 \\
        --pretrained runs/water/source_model.pt --method focus --iterations 4 --seed 0
"""

import sys

from focus_drake.cli import main
from focus_drake.domains.water import WATER_DEFAULTS

DEFAULT_FLAGS = {
    "--scenario": "target_watering",
    "--phi": WATER_DEFAULTS["phi"],
    "--episodes-per-iteration": str(WATER_DEFAULTS["episodes_per_iteration"]),
    "--planner-max-extensions": str(WATER_DEFAULTS["planner_max_extensions"]),
    "--planner-time-limit-s": str(WATER_DEFAULTS["planner_time_limit_s"]),
}


def water_online_argv(argv):
    """``focus-drake online`` arguments: ``argv`` plus every watering default it does not set."""
    given = {a.split("=", 1)[0] for a in argv if a.startswith("--")}
    extra = [x for flag, value in DEFAULT_FLAGS.items() if flag not in given for x in (flag, value)]
    if "--resume" in given:
        extra = []  # a resumed run keeps its config.json
    return ["online", *argv, *extra]


if __name__ == "__main__":
    sys.exit(main(water_online_argv(sys.argv[1:])))
