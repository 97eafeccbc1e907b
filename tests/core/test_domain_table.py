"""The domain table (focus_drake/domains/table.py) is the only place that knows the domains: a
fake third domain added to it (tests/support/moon_domain.py, plain Python) is found by every
dispatcher by name - the Domain, the scenario loader (by the file's ``domain:`` field), the
environment, the episode recorder, the replay style of ``view --run`` and the shipped model's
name - without an edit anywhere else and without building a Drake scene; a name that is not in
the table is one exact line naming it and the known ones."""

import ast
import sys
from pathlib import Path

import pytest

from focus_drake.domains import base
from focus_drake.domains.table import DOMAIN_TABLE, PIECES, DomainEntry, domain_piece, known_domains
from focus_drake.errors import ScenarioError, UnknownDomainError, UserError

REPO = Path(__file__).resolve().parents[2]
MOON = DomainEntry(
    domain="moon_domain",
    scenario_loader="moon_domain:load_moon_scenario",
    environment="moon_domain:MoonEnvironment",
    episode_recorder="moon_domain:record_episode",
    replay_style="moon_domain:replay_style",
    pretrained="source_moon",
)


@pytest.fixture(autouse=True)
def shipped_registry(monkeypatch):
    """The domain registry with the shipped domains only, restored after the test (other tests
    register toy domains with register_domain, which the known list would name too)."""
    monkeypatch.setattr(base, "_REGISTRY", {k: v for k, v in base._REGISTRY.items() if k in ("rope", "water")})


@pytest.fixture
def moon(monkeypatch, tmp_path):
    """The fake domain in the table (undone after the test: table, domain registry, module)."""
    monkeypatch.setitem(DOMAIN_TABLE, "moon", MOON)
    monkeypatch.delitem(sys.modules, "moon_domain", raising=False)
    scenario = tmp_path / "crater.yaml"
    scenario.write_text("domain: moon\nname: crater\n")
    yield scenario
    sys.modules.pop("moon_domain", None)


def test_the_shipped_table_names_pieces_that_exist():
    """Every "module:attribute" of the shipped entries is a module of the package defining that
    name (read with ast: resolving them would import Drake, which tests/core runs without)."""
    assert known_domains() == ["rope", "water"]
    assert set(PIECES) == {"scenario_loader", "environment", "episode_recorder", "replay_style"}
    for name, entry in DOMAIN_TABLE.items():
        for piece in ("domain", *PIECES):
            module, _, attribute = getattr(entry, piece).partition(":")
            path = REPO.joinpath(*module.split(".")).with_suffix(".py")
            assert path.exists(), (name, piece, module)
            tree = ast.parse(path.read_text())
            defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
            defined |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
                        if isinstance(t, ast.Name)}
            if attribute:
                assert attribute in defined, (name, piece, getattr(entry, piece))
            else:  # the domain module registers its domain under the table's name
                assert f'register_domain("{name}"' in path.read_text(), (name, module)
        assert (REPO / "models" / "pretrained" / f"{entry.pretrained}.pt").exists(), entry.pretrained
    from focus_drake.paths import default_pretrained

    assert [default_pretrained(d) for d in known_domains()] == ["source_rope", "source_watering"]


def test_a_third_domain_in_the_table_is_found_by_every_dispatcher(moon, tmp_path):
    from focus_drake.domains.base import get_domain
    from focus_drake.domains.table import known_domains
    from focus_drake.paths import default_pretrained
    from focus_drake.domains import registry
    from focus_drake.runs import episode_replay, replays
    from focus_drake.runs.domain_configs import scenario_domain
    from focus_drake.runs.online.config import default_pretrained_for

    assert "moon_domain" not in sys.modules  # nothing imported it yet: the table is lazy
    assert get_domain("moon").name == "moon"
    import moon_domain

    assert tuple(known_domains()) == ("rope", "water", "moon")
    assert scenario_domain(moon) == "moon"
    scenario = registry.load_any_scenario(moon)  # by the file's domain: field
    assert (scenario.domain, scenario.name) == ("moon", "crater")
    assert registry.environment_class("moon") is moon_domain.MoonEnvironment
    env = registry.make_environment(moon)
    assert isinstance(env, moon_domain.MoonEnvironment) and env.domain.name == "moon"
    assert replays.episode_recorder("moon") is moon_domain.record_episode
    metrics = replays.record_episode(env, None, "a task", None, tmp_path / "x.html", evaluation=False)
    assert metrics == {"recorded_by": "moon", "task": "a task", "replay": str(tmp_path / "x.html"),
                       "evaluation": False}
    style = episode_replay.replay_style(env)  # what view --run draws the episode with
    assert isinstance(style, moon_domain.MoonReplayStyle) and style.env is env
    assert default_pretrained("moon") == "source_moon"
    assert default_pretrained_for(str(moon)) == "source_moon"
    assert moon_domain.CALLS == ["scenario_loader", "scenario_loader", "environment",
                                 "episode_recorder", "replay_style"]
    for piece in PIECES:
        assert domain_piece("moon", piece) is not None


def test_an_unknown_domain_is_one_exact_line(moon, tmp_path, capsys):
    from focus_drake.domains.base import get_domain
    from focus_drake.domains.table import known_domains
    from focus_drake.paths import default_pretrained
    from focus_drake.domains import registry
    from focus_drake.runs import episode_replay, replays

    line = "unknown domain 'mars'; known: rope, water, moon"
    for lookup in (get_domain, registry.environment_class, replays.episode_recorder,
                   default_pretrained, lambda name: domain_piece(name, "replay_style")):
        with pytest.raises(UnknownDomainError) as info:
            lookup("mars")
        assert str(info.value) == line
        assert isinstance(info.value, KeyError) and isinstance(info.value, UserError)
    # In a scenario file: the file and the field are named as well.
    mars = tmp_path / "mars.yaml"
    mars.write_text("domain: mars\n")
    with pytest.raises(ScenarioError) as info:
        registry.load_any_scenario(mars)
    assert str(info.value) == f"{mars}: domain: unknown domain 'mars' (known: rope, water, moon)"
    # On the command line: one line on stderr, exit code 2.
    from focus_drake.cli import main

    assert main(["collect", "--scenario", str(mars), "--out", str(tmp_path / "out"),
                 "--trajectories", "1"]) == 2
    err = capsys.readouterr().err
    assert err == f"focus-drake collect: {mars}: domain: unknown domain 'mars' (known: rope, water, moon)\n"


def test_without_the_fake_domain_the_known_list_is_the_shipped_one():
    from focus_drake.domains.base import get_domain
    from focus_drake.domains.table import known_domains

    with pytest.raises(UnknownDomainError) as info:
        get_domain("moon")
    assert str(info.value) == "unknown domain 'moon'; known: rope, water"
    with pytest.raises(UnknownDomainError) as info:
        domain_piece(["a", "list"], "environment")  # a malformed name from a YAML file
    assert str(info.value) == "unknown domain ['a', 'list']; known: rope, water"
