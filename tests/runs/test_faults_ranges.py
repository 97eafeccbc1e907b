"""One range for every setting, at the start and on resume (issue 30 item 2).

Before, the flags had no upper bound while config.json's check capped floats at 1e6:
`online --episode-time-limit-s 1e9` ran its episodes, then refused its own config.json on every
--resume; `--seed 1000000000000000000` died at the first fine-tune with a traceback. Now the
flags, the domains' YAML defaults and config.json share the rules (checks.inputs.ONLINE_RULES,
checks.fields.MAX_MAGNITUDE and SEED_RULE): what is refused is refused before any work, and a
value at a bound is accepted when the run starts and when it resumes.
"""

from __future__ import annotations

from dataclasses import fields

import pytest

from focus_drake.cli import build_parser, main
from focus_drake.checks.fields import MAX_MAGNITUDE, SEED_RULE
from focus_drake.errors import UserError

ONLINE = ["online", "--scenario", "source_rope", "--pretrained", "source_rope", "--no-progress"]


@pytest.mark.parametrize("argv, words", [
    (["--episode-time-limit-s", "1e9"], "--episode-time-limit-s: 1e+09 is out of range (|value| <= 1e+06)"),
    (["--planner-time-limit-s", "2e6"], "--planner-time-limit-s: 2e+06 is out of range (|value| <= 1e+06)"),
    (["--dynamics-lr", "1e308"], "--dynamics-lr: 1e+308 is out of range (|value| <= 1e+06)"),
    (["--seed", "1000000000000000000"], "--seed: must be <= 4294967295, got 1000000000000000000"),
], ids=["episode-time-limit", "planner-time-limit", "dynamics-lr", "seed"])
def test_online_refuses_at_the_start_what_its_resume_would_refuse(argv, words, tmp_path, capsys):
    capsys.readouterr()
    rc = main([*ONLINE, "--run", str(tmp_path / "run"), *argv])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and words in lines[0], lines
    assert not (tmp_path / "run").exists()


def test_collect_and_sweep_refuse_a_seed_beyond_the_bound(tmp_path, capsys):
    for argv, words in (
            (["collect", "--scenario", "source_rope", "--trajectories", 1, "--out", tmp_path / "d", "--seed", 2**64],
             "--seed: must be <= 4294967295, got 18446744073709551616"),
            (["sweep", "--root", tmp_path / "s", "--scenario", "source_rope", "--pretrained", "source_rope",
              "--seeds", f"0,{2**32}"], "--seeds: each must be <= 4294967295")):
        capsys.readouterr()
        rc = main([str(a) for a in argv])
        lines = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and words in lines[0], lines
    assert not (tmp_path / "d").exists() and not (tmp_path / "s").exists()


def test_a_run_started_at_the_bounds_is_accepted_on_resume(tmp_path):
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.runs.online.run_folder import read_config
    from focus_drake.commands.arguments import check_args

    at_bounds = dict(episode_time_limit_s=MAX_MAGNITUDE, planner_time_limit_s=MAX_MAGNITUDE,
                     dynamics_lr=MAX_MAGNITUDE, seed=SEED_RULE[2])
    start = build_parser().parse_args(
        [*ONLINE, "--run", str(tmp_path / "run"), "--iterations", "2", "--episodes-per-iteration", "1",
         *[x for k, v in at_bounds.items() for x in (f"--{k.replace('_', '-')}", repr(v))]])
    check_args(start)  # accepted at the start ...
    cfg = OnlineConfig(scenario="source_rope", pretrained="source_rope", iterations=2,
                       episodes_per_iteration=1, **at_bounds)
    OnlineRun(tmp_path / "run", cfg)
    assert {k: getattr(read_config(tmp_path / "run"), k) for k in at_bounds} == at_bounds
    check_args(build_parser().parse_args(["online", "--run", str(tmp_path / "run"), "--resume"]))  # ... and on resume


def test_every_online_rule_is_the_flags_and_the_config_files():
    """For every OnlineConfig number: the flag check and the config.json check agree at and
    just beyond its bound (the float cap for floats, the rule's upper bound where it has one)."""
    from focus_drake.checks.inputs import ONLINE_RULES, check_number
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.run_folder import check_config_fields

    checked = 0
    for f in fields(OnlineConfig):
        rule = ONLINE_RULES.get(f.name, (None, True, None))
        default = getattr(OnlineConfig(pretrained="x"), f.name)
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue
        bound = rule[2] if rule[2] is not None else (MAX_MAGNITUDE if isinstance(default, float) else None)
        if bound is None:
            continue
        for value, ok in ((type(default)(bound), True), (type(default)(bound) + (1 if isinstance(default, int) else bound * 1e-6), False)):
            results = []
            for check in (lambda: check_number(f"--{f.name}", value, rule),
                          lambda: (check_config_fields({f.name: value}, "config.json"),
                                   check_number(f"config.json: field '{f.name}'", value, rule))):
                try:
                    check()
                    results.append(True)
                except UserError:
                    results.append(False)
            assert results == [ok, ok], (f.name, value, results)
        checked += 1
    assert checked >= 5  # (episode and planner time limits, learning rates, seed, workers, ...)
