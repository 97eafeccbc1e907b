"""Domain definitions: what differs between the rope and the watering tasks.

A :class:`~focus_drake.domains.base.Domain` holds the state/action layout, the model-error
distance, gamma (FOCUS) and d_max (planner), the goal test and the feature transform used by
the dynamics model. Everything in ``learning``, ``planning`` and ``online`` is generic over it.
Where each domain's pieces live (its Domain module, scenario loader, environment, episode
recorder, replay style, shipped model) is the domain table's: :mod:`focus_drake.domains.table`;
:mod:`focus_drake.domains.registry` turns a scenario into its loader's result and its
environment by the scenario's ``domain:`` field. Each name is imported from its module (this
file holds none).
"""
