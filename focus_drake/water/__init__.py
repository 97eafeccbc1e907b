"""The watering domain, in one package (the same shape as :mod:`focus_drake.rope`): a
reduced-order water model inside a Drake pouring diagram.

* :mod:`focus_drake.water.domain` - the watering Domain (pure numpy/torch).
* :mod:`focus_drake.water.planning` - the planning problem (pure numpy).
* :mod:`focus_drake.water.water_model` - the water equations and the ``WaterSystem`` LeafSystem.
* :mod:`focus_drake.water.scenario` - typed scenario dataclasses (``diagrams/*_watering.yaml``).
* :mod:`focus_drake.water.systems` - the ``PourController`` LeafSystem (goal pose -> filtered
  command -> the joint servos' desired state), and ``DesiredStateHold`` (a station built
  without the controller).
* :mod:`focus_drake.water.station` - ``MakeWateringStation`` / ``build_watering_diagram(scenario)``.
* :mod:`focus_drake.water.env` - ``WaterEnvironment(scenario)``, the Environment API.
* :mod:`focus_drake.water.replay` - ``record_pour(scenario, out_html)`` and ``replay_style``, how
  episode replays draw the scene (``focus-drake plan --record``, ``view --run``).

Nothing is imported here so that ``import focus_drake.water`` stays cheap.
"""
