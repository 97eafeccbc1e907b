"""The rope domain, in one package (the same shape as :mod:`focus_drake.water`).

============================  ==============================================================
module                        what it holds
============================  ==============================================================
``domain``                    the rope :class:`~focus_drake.domains.base.Domain` (pure numpy/torch;
                              the state layout follows ``rope.num_points``)
``scenario``                  the scenario dataclasses and their typed YAML loader
                              (``load_scenario``)
``model``                     the chain: ``add_rope``, ``attach_rope_end``, ``arc_points``
``station``                   ``MakeRopeStation``: scenario -> a named Diagram (source scene)
``station_parts``             the parts every station is built from (``RopeStation``, ...)
``target_scene``              the target scene: dual-arm robot, engine bay, controller
``robot``, ``kinematics``     the robot model and its Pinocchio kinematics (IK, reachability)
``systems``                   sensors, the gripper driver, the bimanual controller, status words
``env``                       ``RopeEnvironment``: one action in, one settled transition out,
                              and its planning problem
``replay``                    recorded and re-simulated episodes in Meshcat
============================  ==============================================================

Importing this package imports nothing else (so ``focus_drake.rope.domain`` stays free of
Drake); each name is imported from its module.
"""
