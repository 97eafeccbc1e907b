"""What a Drake user meets first (issue 29): help() shows every system's ports, the generic
systems work for both domains and are exported from focus_drake.systems, a scenario of the other
domain is one clear line, a Path builds a station, and the planner system is one call from a
planning problem."""

from __future__ import annotations

import pydoc
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.errors import ScenarioError
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.paths import scenarios_dir
from focus_drake.planning.rrt import PlannerConfig, plan
from port_docs import documented_ports

torch.set_num_threads(1)


def _dynamics(domain_name: str) -> DynamicsModel:
    torch.manual_seed(0)
    domain = get_domain(domain_name)
    model = DynamicsModel(domain, DynamicsConfig(hidden=(16,)))
    rng = np.random.default_rng(0)
    s = rng.normal(size=(40, domain.state_dim))
    a = s[:, list(domain.action_reference_indices)] + rng.normal(0, 0.05, (40, domain.action_dim))
    return model.fit_normalizers(s, a, s + rng.normal(0, 0.01, s.shape))


def _mde(domain_name: str) -> ModelDeviationEstimator:
    return ModelDeviationEstimator(get_domain(domain_name),
                                   MDEConfig(use_voxels=False, mlp_hidden=(8,), head_hidden=8), seed=0)


def _port_names(system) -> list[str]:
    return ([system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
            + [system.get_output_port(i).get_name() for i in range(system.num_output_ports())])


@pytest.fixture(scope="module")
def stations():
    from focus_drake.rope.station import MakeRopeStation
    from focus_drake.water.station import MakeWateringStation

    return {"rope": MakeRopeStation(Path(scenarios_dir() / "source_rope.yaml")),  # a Path
            "water": MakeWateringStation("source_watering"),
            "water_without_controller": MakeWateringStation("source_watering", pour_controller=False)}


def test_a_path_builds_a_rope_station(stations):
    station = stations["rope"]
    assert station.scenario.name == "source_rope"
    assert station.GetOutputPort("rope_state").size() == 75


def test_help_of_every_exported_system_names_its_ports(stations):
    """help(cls) (pydoc's text) contains each port of a built instance, and each port its
    pydrake_system block lists; the block is in the class docstring, where help() looks."""
    import focus_drake.systems as generic
    from focus_drake.rope.analytic import AnalyticRopeDynamics
    from focus_drake.rope.systems.bimanual_controller import BimanualGripperController
    from focus_drake.water.systems.desired_state_hold import DesiredStateHold
    from focus_drake.water.systems.pour_controller import PourController

    rope, water = stations["rope"], stations["water"]
    instances = [
        generic.LearnedDynamicsSystem(_dynamics("rope")),
        generic.LearnedDynamicsSystem(_dynamics("water")),
        generic.ModelDeviationEstimatorSystem(_mde("rope")),
        generic.ModelDeviationEstimatorSystem(_mde("water")),
        generic.RRTPlannerSystem(get_domain("rope"), AnalyticRopeDynamics(), None, None,
                                 lambda state, k, rng: (np.zeros((k, 6)), np.ones(k, int))),
        generic.PlanExecutor(6),
        rope, water, stations["water_without_controller"],
        rope.GetSubsystemByName("gripper_driver"),
        rope.GetSubsystemByName("rope_state_sensor"),
        rope.GetSubsystemByName("rope_contact_sensor"),
        BimanualGripperController(),
        water.GetSubsystemByName("pour_controller"),
        water.GetSubsystemByName("water"),
        DesiredStateHold(np.zeros(8)),
    ]
    covered = {type(system) for system in instances}
    assert {getattr(generic, name) for name in generic.__all__} <= covered
    assert PourController in covered
    for system in instances:
        cls = type(system)
        text = pydoc.render_doc(cls, renderer=pydoc.plaintext)
        assert ".. pydrake_system::" in (cls.__doc__ or ""), cls.__name__
        block = documented_ports(cls.__doc__)
        for name in _port_names(system) + block["input_ports"] + block["output_ports"]:
            assert name in text, (cls.__name__, name)
        assert cls.__init__.__doc__, f"{cls.__name__}.__init__ has no docstring"


def test_focus_drake_systems_exports_its_systems():
    import focus_drake.systems as generic
    from focus_drake.systems import (LearnedDynamicsSystem, ModelDeviationEstimatorSystem,
                                     PlanExecutor, RRTPlannerSystem)
    from focus_drake.systems import learned_dynamics, mde_system, planner

    assert LearnedDynamicsSystem is learned_dynamics.LearnedDynamicsSystem
    assert ModelDeviationEstimatorSystem is mde_system.ModelDeviationEstimatorSystem
    assert (RRTPlannerSystem, PlanExecutor) == (planner.RRTPlannerSystem, planner.PlanExecutor)
    assert set(generic.__all__) <= set(dir(generic))
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        generic.Nope  # noqa: B018


def test_learned_dynamics_and_mde_systems_work_for_the_water_domain():
    from pydrake.systems.framework import DiagramBuilder

    from focus_drake.systems import LearnedDynamicsSystem, ModelDeviationEstimatorSystem

    model, mde = _dynamics("water"), _mde("water")
    learned = LearnedDynamicsSystem(model)
    deviation = ModelDeviationEstimatorSystem(mde)
    assert _port_names(learned) == ["state", "action", "predicted_state"]
    assert _port_names(deviation) == ["state", "action", "predicted_state", "predicted_error"]
    builder = DiagramBuilder()
    builder.AddSystem(learned)
    builder.AddSystem(deviation)
    builder.Connect(learned.GetOutputPort("predicted_state"), deviation.GetInputPort("predicted_state"))
    for name in ("state", "action"):
        builder.ExportInput(learned.GetInputPort(name), name)
        builder.ConnectInput(name, deviation.GetInputPort(name))
    builder.ExportOutput(deviation.GetOutputPort("predicted_error"), "predicted_error")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    state = np.array([-0.3, 0.1, 0.2, 0.4, 0.2, 0.0, 0.0, 1.0, 0.0])
    action = np.array([-0.25, 0.1, 0.5])
    diagram.GetInputPort("state").FixValue(context, state)
    diagram.GetInputPort("action").FixValue(context, action)
    error = diagram.GetOutputPort("predicted_error").Eval(context)
    predicted = model.predict(state, action)
    np.testing.assert_allclose(
        learned.GetOutputPort("predicted_state").Eval(learned.GetMyContextFromRoot(context)),
        predicted, atol=1e-12)
    assert error[0] == pytest.approx(mde.predict_error(state[None], action[None], predicted[None])[0],
                                     rel=1e-6)
    assert learned.forward_count == 1
    np.testing.assert_array_equal(learned.predict_batch(state[None], action[None]),
                                  model.predict(state[None], action[None]))


def test_a_scenario_of_the_other_domain_is_one_line_naming_its_station():
    from focus_drake.rope.scenario import load_scenario
    from focus_drake.rope.station import MakeRopeStation
    from focus_drake.water.station import MakeWateringStation

    watering = scenarios_dir() / "source_watering.yaml"
    with pytest.raises(ScenarioError) as info:
        MakeRopeStation("source_watering")
    assert str(info.value) == (
        f"{watering}: domain: a water scenario, not a rope one: build its station with "
        f"MakeWateringStation (focus_drake.water.station), load it with load_watering_scenario "
        f"(focus_drake.water.scenario)")
    with pytest.raises(ScenarioError, match="a water scenario, not a rope one"):
        load_scenario(watering)  # a Path, to the loader
    with pytest.raises(ScenarioError) as info:
        MakeWateringStation(Path(scenarios_dir() / "target_rope.yaml"))
    assert str(info.value) == (
        f"{scenarios_dir() / 'target_rope.yaml'}: domain: a rope scenario, not a water one: "
        f"build its station with MakeRopeStation (focus_drake.rope.station), load it with "
        f"load_scenario (focus_drake.rope.scenario)")


def test_planner_system_from_a_planning_problem_plans_as_the_online_loop():
    """RRTPlannerSystem.from_problem passes the problem's five pieces as the online episode
    passes them to plan(): same plan as the direct call (the water planning problem, with a
    stand-in container model)."""
    from focus_drake.planning.problem import PlanningProblem
    from focus_drake.systems import RRTPlannerSystem
    from focus_drake.water.planning import make_water_planning_problem
    from focus_drake.water.scenario import load_watering_scenario

    water = get_domain("water")
    problem = make_water_planning_problem(load_watering_scenario("source_watering"), 2)
    assert isinstance(problem, PlanningProblem) and problem.projection is not None

    class ContainerKinematics:  # the container goes where it is sent; no water moves
        def predict(self, states, actions):
            nxt = np.array(states, dtype=float)
            nxt[:, [0, 1, 3]] = actions
            return nxt

    config = PlannerConfig(max_extensions=20, smoothing_tries=2)
    planner = RRTPlannerSystem.from_problem(water, ContainerKinematics(), None, problem, config,
                                            seed=3, goal_size=2, state_port_name="object_state",
                                            gripper_port_name="container_pose")
    context = planner.CreateDefaultContext()
    state = np.array([-0.3, 0.1, 0.2, 0.4, 0.2, 0.0, 0.0, 1.0, 0.0])
    planner.GetInputPort("object_state").FixValue(context, state[[2, 4, 5, 6, 7, 8]])
    planner.GetInputPort("container_pose").FixValue(context, state[[0, 1, 3]])
    planner.GetInputPort("goal").FixValue(context, [0.75, 0.02])
    result = planner.plan_now(context)
    direct = plan(state, np.array([0.75, 0.02]), ContainerKinematics(), None, problem.feasible,
                  problem.sample_actions, water, config, planner.rng_for(1),
                  projection=problem.projection, sample_target=problem.sample_target,
                  action_norm=problem.action_norm)
    assert result.stats.extensions == direct.stats.extensions > 0
    for name in ("actions", "states", "tree_states", "tree_parents"):
        np.testing.assert_array_equal(getattr(result, name), getattr(direct, name))


def test_the_meshcat_parameters_have_type_hints():
    import inspect

    from focus_drake import viz
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.station import MakeRopeStation
    from focus_drake.domains.registry import make_environment
    from focus_drake.water.env import WaterEnvironment
    from focus_drake.water.station import MakeWateringStation

    for function in (MakeRopeStation, MakeWateringStation, RopeEnvironment.__init__,
                     WaterEnvironment.__init__, make_environment, viz.add_visualizer,
                     viz.draw_goals, viz.frame_scene):
        annotation = inspect.signature(function).parameters["meshcat"].annotation
        assert "Meshcat" in str(annotation), (function.__qualname__, annotation)


def test_view_with_a_duration_says_how_long_it_serves_not_how_to_stop(capsys):
    import time

    from focus_drake.commands import view

    t0 = time.monotonic()
    view._serve(0.3)
    assert time.monotonic() - t0 >= 0.3
    assert capsys.readouterr().out == "Serving the scene for 0.3 s.\n"


def test_the_command_line_keeps_drake_info_lines_off_after_pydrake_resets_the_level():
    import logging

    from focus_drake.cli import main

    logger = logging.getLogger("drake")
    level = logger.level
    with pytest.raises(SystemExit):  # argparse exits after --help, as main() set up logging
        main(["view", "--help"])
    try:
        logger.setLevel(logging.INFO)  # what importing pydrake after main() started does
        info = logging.LogRecord("drake", logging.INFO, __file__, 1, "Allocating contexts", None, None)
        warning = logging.LogRecord("drake", logging.WARNING, __file__, 1, "a warning", None, None)
        assert not logger.filter(info) and logger.filter(warning)
    finally:
        logger.setLevel(level)


def test_drake_info_lines_are_kept_off_for_the_command_line_only(monkeypatch):
    """A library user's target station leaves Drake's logging as it is (the collision checker's
    "Allocating contexts" INFO line is theirs to filter); the command line and the workers it
    starts (the environment variable it sets) keep it off the console."""
    import logging

    from focus_drake.rope.systems import bimanual_controller as bc

    logger = logging.getLogger("drake")
    monkeypatch.setattr(logger, "level", logging.INFO)
    monkeypatch.delenv(bc.QUIET_DRAKE_INFO_ENV, raising=False)
    with bc._quiet_drake_info():
        assert logger.isEnabledFor(logging.INFO)  # a library user: untouched
    monkeypatch.setenv(bc.QUIET_DRAKE_INFO_ENV, "1")  # what focus_drake.cli.main sets
    with bc._quiet_drake_info():
        assert not logger.isEnabledFor(logging.INFO)
    assert logger.level == logging.INFO  # restored after the block


def test_the_command_line_sets_the_variable_its_workers_read(monkeypatch):
    """Set while the command runs (its workers start then and inherit it); removed when main()
    returns, so that a process calling main() (a notebook, a test) keeps Drake's logging."""
    import os

    import focus_drake.cli as cli
    from focus_drake.commands import arguments
    from focus_drake.errors import InputError
    from focus_drake.rope.systems.bimanual_controller import QUIET_DRAKE_INFO_ENV

    assert cli.QUIET_DRAKE_INFO_ENV == QUIET_DRAKE_INFO_ENV
    monkeypatch.delenv(QUIET_DRAKE_INFO_ENV, raising=False)
    during = []

    def seen(args):
        during.append(os.environ.get(QUIET_DRAKE_INFO_ENV))
        raise InputError("stop here")  # the command ends (one line, exit code 2)

    monkeypatch.setattr(arguments, "check_args", seen)
    assert cli.main(["view", "--scenario", "source_rope"]) == 2
    assert during == ["1"] and QUIET_DRAKE_INFO_ENV not in os.environ
    monkeypatch.setenv(QUIET_DRAKE_INFO_ENV, "0")  # a caller's own value is given back
    assert cli.main(["view", "--scenario", "source_rope"]) == 2
    assert during == ["1", "1"] and os.environ[QUIET_DRAKE_INFO_ENV] == "0"
