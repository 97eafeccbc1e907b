"""Domain definitions: what differs between the rope and the watering tasks.

A :class:`~focus_drake.domains.base.Domain` holds the state/action layout, the model-error
distance, gamma (FOCUS) and d_max (planner), the goal test and the feature transform used by
the dynamics model. Everything in ``learning``, ``planning`` and ``online`` is generic over it.
"""

from focus_drake.domains.base import Domain, get_domain, register_domain

__all__ = ["Domain", "get_domain", "register_domain"]
