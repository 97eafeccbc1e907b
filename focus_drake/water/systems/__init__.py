"""The watering scene's Drake systems: the pour controller (goal pose -> the container's
desired state; :mod:`~focus_drake.water.systems.pour_controller`) and the desired-state hold of
a station built without it (:mod:`~focus_drake.water.systems.desired_state_hold`)."""
