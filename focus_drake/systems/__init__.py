"""Reusable Drake systems for any domain (thin adapters over the pure cores)::

    from focus_drake.systems import LearnedDynamicsSystem, ModelDeviationEstimatorSystem
    from focus_drake.systems import PlanExecutor, RRTPlannerSystem

=================================  ===========================================================
system                             what it does (its class docstring lists its ports)
=================================  ===========================================================
``LearnedDynamicsSystem``          the torch dynamics model: state parts + action -> the
                                   predicted state parts (one cached forward pass)
``ModelDeviationEstimatorSystem``  the torch MDE: state, action, prediction -> predicted_error
``RRTPlannerSystem``               plans on demand with the batched RRT (abstract ``plan``)
``PlanExecutor``                   feeds a plan's actions to a station's ``action`` input
=================================  ===========================================================

The names are imported on first use (PEP 562), so that ``import focus_drake.systems`` (which
importing any of its modules runs) loads neither torch nor the planner until one is asked for.
The rope scene's systems are in :mod:`focus_drake.rope.systems`, the watering scene's in
:mod:`focus_drake.water.systems`.
"""

__all__ = ["LearnedDynamicsSystem", "ModelDeviationEstimatorSystem", "RRTPlannerSystem",
           "PlanExecutor"]


def __getattr__(name):
    # Plain imports (not import_module) so that the import graph's checks see them.
    if name == "LearnedDynamicsSystem":
        from focus_drake.systems.learned_dynamics import LearnedDynamicsSystem

        return LearnedDynamicsSystem
    if name == "ModelDeviationEstimatorSystem":
        from focus_drake.systems.mde_system import ModelDeviationEstimatorSystem

        return ModelDeviationEstimatorSystem
    if name in ("RRTPlannerSystem", "PlanExecutor"):
        from focus_drake.systems import planner

        return getattr(planner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
