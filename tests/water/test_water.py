"""The watering domain: water model equations, the Drake scene, the environment and the domain."""

import math
import os

import numpy as np
import pytest

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")

from focus_drake.domains.base import get_domain  # noqa: E402
from focus_drake.water import water_model as wm  # noqa: E402
from focus_drake.water.scenario import load_watering_scenario  # noqa: E402

GEOM = wm.ContainerGeometry(0.10, 0.10, 0.16)
TARGET = wm.TargetOpening((0.40, 0.0, 0.0), wm.ContainerGeometry(0.20, 0.20, 0.12))


# -- pure equations --------------------------------------------------------------------------

def test_capacity_upright_continuous_and_zero_on_its_side():
    assert wm.capacity(0.0, GEOM) == pytest.approx(0.10 * 0.10 * 0.16)
    # The two branches meet where the surface passes through the far floor corner.
    corner = math.atan(GEOM.height / GEOM.width)
    assert wm.capacity(corner - 1e-9, GEOM) == pytest.approx(wm.capacity(corner + 1e-9, GEOM), rel=1e-6)
    assert wm.capacity(math.pi / 2, GEOM) == 0.0
    assert wm.capacity(-0.7, GEOM) == wm.capacity(0.7, GEOM)
    angles = np.linspace(0.0, math.pi / 2, 50)
    caps = [wm.capacity(a, GEOM) for a in angles]
    assert np.all(np.diff(caps) < 0)


def test_no_outflow_when_upright_and_below_the_lip():
    v = 0.10 * 0.10 * 0.15
    for dt in (0.01, 1.0, 100.0):
        assert wm.outflow(v, 0.0, dt, GEOM, wm.WaterParameters()) == (0.0, 0.0)
    # Tilted, but not far enough for a 0.08 m fill to reach the lip (capacity > volume).
    assert wm.outflow(0.10 * 0.10 * 0.08, 0.5, 1.0, GEOM, wm.WaterParameters())[0] == 0.0


def test_outflow_grows_with_head_and_never_exceeds_the_excess():
    p = wm.WaterParameters()
    theta = 1.0
    cap = wm.capacity(theta, GEOM)
    flows = [wm.outflow(cap + e, theta, 0.01, GEOM, p)[0] for e in (1e-6, 1e-5, 1e-4)]
    assert flows[0] < flows[1] < flows[2]
    # Weir law: q ~ h^(3/2), so 10x the excess gives ~31.6x the (short-step) flow.
    assert flows[1] / flows[0] == pytest.approx(10**1.5, rel=0.05)
    big, _ = wm.outflow(cap + 1e-4, theta, 1e6, GEOM, p)
    assert 0.0 < big <= 1e-4 + 1e-18


def test_higher_viscosity_gives_slower_outflow():
    theta, v = 1.2, 0.10 * 0.10 * 0.08
    thin = wm.outflow(v, theta, 0.05, GEOM, wm.WaterParameters(viscosity=1.0))[0]
    thick = wm.outflow(v, theta, 0.05, GEOM, wm.WaterParameters(viscosity=3.0))[0]
    assert 0.0 < thick < 0.9 * thin


def test_stream_lands_in_target_only_through_its_opening():
    p = wm.WaterParameters()
    v0 = 0.10 * 0.10 * 0.08
    volumes = np.array([v0, 0.0, 0.0, 0.0])
    still = np.zeros(4)
    # Lip above the target's opening: everything that leaves goes in.
    over, _ = wm.water_step(volumes, [0.25, 0.0, 0.25, 1.4], still, 0.05, GEOM, p, TARGET, None)
    assert over[wm.CONTROL] < v0 and over[wm.SPILLED] == 0.0
    assert over[wm.TARGET] == pytest.approx(v0 - over[wm.CONTROL], rel=1e-12)
    # Pouring over the other lip, away from the target: all spilled.
    away, _ = wm.water_step(volumes, [0.25, 0.0, 0.25, -1.4], still, 0.05, GEOM, p, TARGET, None)
    assert away[wm.TARGET] == 0.0 and away[wm.SPILLED] > 0.0
    # Half the sheet beside the opening in y: half captured.
    half, _ = wm.water_step(volumes, [0.25, 0.10, 0.25, 1.4], still, 0.05, GEOM, p, TARGET, None)
    out = v0 - half[wm.CONTROL]
    assert half[wm.TARGET] == pytest.approx(0.5 * out, rel=1e-9)


def test_pouring_on_the_plant_splashes_a_fraction_out():
    p = wm.WaterParameters(splash_fraction=0.4)
    plant = wm.PlantFootprint(x=0.40, y=0.0, half_size=0.05, top=0.20)
    v0 = 0.10 * 0.10 * 0.08
    new, info = wm.water_step([v0, 0, 0, 0], [0.25, 0.0, 0.25, 1.4], np.zeros(4), 0.05, GEOM, p, TARGET, plant)
    out = v0 - new[wm.CONTROL]
    assert info["on_plant_fraction"] == pytest.approx(1.0)
    assert new[wm.ON_PLANT] == pytest.approx(out)
    assert new[wm.SPILLED] == pytest.approx(0.4 * out, rel=1e-9)
    assert new[wm.TARGET] == pytest.approx(0.6 * out, rel=1e-9)


# -- scenario ---------------------------------------------------------------------------------

def test_shipped_scenarios_differ_as_in_the_paper():
    src, tgt = load_watering_scenario("source_watering"), load_watering_scenario("target_watering")
    assert src.plant is None and tgt.plant is not None
    assert tgt.water.viscosity == pytest.approx(3.0 * src.water.viscosity)
    assert tgt.container.height < src.container.height


def test_bad_scenario_names_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("water:\n  fill_height: 0.5\n")
    with pytest.raises(ValueError, match="water.fill_height"):
        load_watering_scenario(bad)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("container:\n  widht: 0.1\n")
    with pytest.raises(ValueError, match="widht"):
        load_watering_scenario(unknown)


# -- domain -----------------------------------------------------------------------------------

def test_water_domain_layout_distance_and_goal():
    d = get_domain("water")
    assert (d.state_dim, d.action_dim, d.gamma, d.d_max) == (9, 3, 0.10, 0.07)
    s = np.array([[0.1, 0.0, 0.25, 0.5, 0.4, 0.0, 0.0, 0.2, 0.79]])
    o = s.copy()
    o[0, 0] += 0.01
    o[0, 3] -= 0.02
    o[0, 7] += 0.1
    o[0, 8] -= 0.2
    assert d.distance(s, o)[0] == pytest.approx(0.01 + 0.02 + 0.5 * 0.1 + 0.5 * 0.2)
    import torch

    assert float(d.distance(torch.tensor(s), torch.tensor(o))[0]) == pytest.approx(0.18)
    np.testing.assert_allclose(d.action_delta(s, np.array([[0.2, 0.1, 1.0]])), [[0.1, 0.1, 0.5]])
    centred = d.centred_state(s)
    np.testing.assert_allclose(centred[0, :3], [-0.3, 0.0, 0.25])
    np.testing.assert_allclose(centred[0, 4:7], 0.0)
    # 79% in the target, 1% spilled: reached; 70% in: 0.05 short; 5% spilled: 0.03 over; not
    # reached, the container's 0.3 m to the target add 0.02/m * 0.3 m.
    assert d.goal_reached(s)[0] and d.goal_distance(s)[0] == 0.0
    short = s.copy()
    short[0, 7:9] = [0.29, 0.70]
    assert not d.goal_reached(short)[0] and d.goal_distance(short)[0] == pytest.approx(0.05 + 0.006)
    spilled = s.copy()
    spilled[0, 7:9] = [0.15, 0.80]
    assert not d.goal_reached(spilled)[0] and d.goal_distance(spilled)[0] == pytest.approx(0.03 + 0.006)
    assert d.goal_reached(torch.tensor(s))[0]
    assert float(d.goal_distance(torch.tensor(short))[0]) == pytest.approx(0.056)
    # Before any pour, a container nearer the target is nearer the goal (so plans that miss the
    # goal still move).
    full = np.array([[0.1, 0.0, 0.25, 0.0, 0.4, 0.0, 0.0, 1.0, 0.0], [0.3, 0.0, 0.25, 0.0, 0.4, 0.0, 0.0, 1.0, 0.0]])
    far, near = d.goal_distance(full)
    assert near < far and far == pytest.approx(0.75 + 0.006)


def test_water_goal_distance_is_zero_exactly_where_the_goal_is_reached():
    d = get_domain("water")
    rng = np.random.default_rng(0)
    s = np.tile([0.1, 0.0, 0.25, 0.5, 0.4, 0.0, 0.0, 0.0, 0.0], (4000, 1))
    s[:, 0:2] += rng.uniform(-0.3, 0.3, (4000, 2))
    target = rng.choice([0.75, 0.75 - 1e-13, 0.7499, 0.8, 0.5], 4000)
    spilled = rng.choice([0.02, 0.02 + 1e-13, 0.0201, 0.0, 0.1], 4000)
    s[:, 8] = target
    s[:, 7] = 1.0 - target - spilled
    reached = d.goal_reached(s, (0.75, 0.02))
    assert 0 < reached.sum() < len(s)
    np.testing.assert_array_equal(d.goal_distance(s, (0.75, 0.02)) == 0.0, reached)


# -- environment (Drake) ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def source_env():
    from focus_drake.water.env import WaterEnvironment

    return WaterEnvironment("source_watering")


@pytest.fixture(scope="module")
def target_env():
    from focus_drake.water.env import WaterEnvironment

    return WaterEnvironment("target_watering")


def test_scene_ports_and_joints(source_env):
    d = source_env.scene.diagram
    for name in ("container_state", "water_volumes", "query_object"):
        assert d.HasOutputPort(name)
    assert d.HasInputPort("goal") and d.HasOutputPort("command")
    plant = source_env.scene.plant
    assert plant.num_positions(source_env.scene.container_instance) == 4
    assert not plant.is_gravity_enabled(source_env.scene.container_instance)
    assert source_env.scene.plant_geometry_ids == frozenset()


def test_env_upright_moves_do_not_pour_and_track(source_env):
    s0 = source_env.reset()
    assert s0.shape == (9,) and s0[7] == 1.0 and s0[8] == 0.0
    tr = source_env.step([0.2, 0.08, 0.0])
    assert tr.feasible and not tr.contact
    np.testing.assert_allclose(tr.next_state[[0, 1, 3]], [0.2, 0.08, 0.0], atol=2e-3)
    assert tr.next_state[2] == pytest.approx(s0[2], abs=1e-3)  # z held
    assert tr.next_state[7] == 1.0 and tr.next_state[8] == 0.0


def test_random_trajectory_starts_use_the_scenario_jitter(source_env):
    from focus_drake.runs.collect import collect_trajectory

    jitter = np.asarray(source_env.scenario.container.initial_jitter_xy)
    home = source_env.reset()[:2]
    starts = [collect_trajectory(source_env, np.random.default_rng([0, k]), 1, 5)["states"][0][:2] for k in range(3)]
    assert len({tuple(np.round(s, 9)) for s in starts}) == 3  # different starts
    for s in starts:
        assert np.all(np.abs(s - home) <= jitter + 1e-9)
    again = collect_trajectory(source_env, np.random.default_rng([0, 1]), 1, 5)["states"][0][:2]
    np.testing.assert_array_equal(again, starts[1])  # same stream, same start


def test_env_pour_from_above_the_opening_fills_the_target(source_env):
    source_env.reset()
    source_env.step([0.25, 0.0, 0.0])
    tr = source_env.step([0.25, 0.0, 1.7])
    vol = source_env.volumes()
    assert tr.next_state[8] > 0.8
    assert vol[wm.SPILLED] == 0.0
    assert tr.next_state[7] + tr.next_state[8] + vol[wm.SPILLED] == pytest.approx(1.0, abs=1e-9)


def test_env_pour_away_from_the_target_spills(source_env):
    source_env.reset()
    source_env.step([-0.05, 0.0, 0.0])
    source_env.step([-0.05, 0.0, 1.7])
    vol = source_env.volumes()
    assert vol[wm.TARGET] == 0.0 and vol[wm.SPILLED] > 0.8


def test_env_refuses_actions_outside_the_workspace(source_env):
    source_env.reset()
    ok, reason = source_env.check_action([0.0, 0.0, 3.0])
    assert not ok and "angle" in reason
    tr = source_env.step([1.0, 0.0, 0.0])
    assert not tr.feasible and "x=" in tr.reason
    np.testing.assert_array_equal(tr.state, tr.next_state)
    assert not source_env.check_action([0.0, 0.0])[0]
    assert not source_env.check_action([np.nan, 0.0, 0.0])[0]


def test_plant_contact_is_reported_in_the_target_scene(target_env, source_env):
    target_env.reset()
    tr = target_env.step([0.45, 0.0, 0.0])  # the container's floor sweeps through the leaves
    assert tr.contact and tr.info["plant_contact"]
    source_env.reset()
    tr = source_env.step([0.45, 0.0, 0.0])  # no plant in the source scene
    assert not tr.contact


def test_pouring_onto_the_plant_is_flagged(target_env):
    target_env.reset()
    target_env.step([0.31, 0.0, 0.0])
    tr = target_env.step([0.31, 0.0, 1.2])
    assert tr.info["poured_on_plant_fraction"] > 0.01
    assert tr.contact
    assert target_env.volumes()[wm.SPILLED] > 0.0


def test_target_viscosity_slows_the_pour():
    from focus_drake.water.env import WaterEnvironment
    from focus_drake.water.scenario import load_watering_scenario as load

    # Same container and no plant: only the viscosity differs.
    thick = load("source_watering")
    thick.water.viscosity = 3.0
    drained = []
    for scenario in (load("source_watering"), thick):
        env = WaterEnvironment(scenario)
        env.step([0.25, 0.0, 0.8])  # tilted, the water just below the lip
        assert env.observe()[7] == 1.0
        env.scenario.control.ticks_per_action = 12  # 0.6 s: the pour is still going on
        env.step([0.25, 0.0, 1.6])
        drained.append(1.0 - env.observe()[7])
    assert 0.0 < drained[1] < 0.9 * drained[0]


@pytest.mark.parametrize("fixture", ["source_env", "target_env"])
def test_random_actions_conserve_volume_without_nan(fixture, request):
    env = request.getfixturevalue(fixture)
    env.reset(state_seed=3)
    rng = np.random.default_rng(7)
    previous, moved = None, 0
    for _ in range(20):
        a, token = env.sample_random_action(rng, previous)
        assert env.check_action(a)[0]
        tr = env.step(a)
        assert tr.feasible and np.all(np.isfinite(tr.next_state))
        total = env._water_port.Eval(env.context)[:3].sum()
        assert abs(total / env.scene.initial_volume - 1.0) < 1e-9
        moved += not np.array_equal(a, previous)
        previous = token
    assert 0 < moved < 20  # repeats happen, and so do new targets


def test_record_pour_writes_html(tmp_path):
    from focus_drake.water.replay import record_pour

    out = tmp_path / "pour.html"
    result = record_pour("source_watering", out, actions=((0.25, 0.0, 0.0), (0.25, 0.0, 1.5)))
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") or "<html" in text[:500]
    assert len(text) > 10_000
    from focus_drake.viz import SEEK_SCRIPT

    assert text.count(SEEK_SCRIPT) == 1  # pour.html#t=end opens it at the final frame
    assert result["target"] > 0.5
