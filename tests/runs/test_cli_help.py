"""``--help`` tells the truth: a default that depends on the domain shows every domain's value
(read here from the YAML files the runs read), and every flag says what it does and its default."""

import argparse
from pathlib import Path

import pytest
import yaml

from focus_drake.cli import build_parser

CONFIGS = Path(__file__).resolve().parents[2] / "focus_drake" / "water" / "configs"

# validation.yaml fields -> the validate flag that sets them (seeds: a count)
VALIDATE_FLAGS = {
    "source_scenario": "--source-scenario", "target_scenario": "--target-scenario",
    "hidden": "--hidden", "phi": "--phi", "actions_per_trajectory": "--actions",
    "source_trajectories": "--source-trajectories",
    "target_train_trajectories": "--target-train-trajectories",
    "target_validation_trajectories": "--target-validation-trajectories",
    "pretrain_epochs": "--pretrain-epochs", "finetune_epochs": "--epochs", "seeds": "--seeds",
}
NO_FLAG = {"validation_transitions", "bootstrap_samples"}  # set only by a config file


def verb_parser(verb) -> argparse.ArgumentParser:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices[verb]


def flag_help(parser, flag) -> str:
    (action,) = [a for a in parser._actions if flag in a.option_strings]
    return action.help


def shown(value) -> str:
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


def flat(text: str) -> str:
    return " ".join(text.split())


def water_yaml(kind: str) -> dict:
    return yaml.safe_load((CONFIGS / f"{kind}.yaml").read_text())


@pytest.mark.parametrize("verb", ["online", "sweep"])
def test_online_help_shows_the_water_defaults_of_its_yaml(verb):
    from focus_drake.runs.online.config import OnlineConfig

    parser = verb_parser(verb)
    page = flat(parser.format_help())
    water = water_yaml("online")
    assert water, "the water online.yaml lists no field: nothing to check"
    for field, value in water.items():
        flag = "--" + field.replace("_", "-")
        text = flag_help(parser, flag)
        rope = getattr(OnlineConfig(), field)  # the rope online.yaml is empty
        assert str(rope) != shown(value), field  # each listed field differs from the rope's
        assert f"the domain's; rope {rope}, water {shown(value)}" in text, (flag, text)
        assert flat(text) in page  # and --help prints it
    assert "focus_drake/<domain>/configs/online.yaml" in page


def test_validate_help_shows_the_water_defaults_of_its_yaml():
    parser = verb_parser("validate")
    page = flat(parser.format_help())
    water = water_yaml("validation")
    small = water.pop("small_run")
    assert set(water) | set(small) <= set(VALIDATE_FLAGS) | NO_FLAG
    for part, fields in (("full", water), ("small", small)):
        for field, value in fields.items():
            if field in NO_FLAG:
                continue
            text = flag_help(parser, VALIDATE_FLAGS[field])
            if part == "small":
                assert "--small:" in text, (field, text)
                text = text.split("--small:")[1]
            else:
                text = text.split("--small:")[0]
            value = len(value) if field == "seeds" else value
            # a value the rope shares is one "default X"; else the two domains' values
            assert f"water {shown(value)}" in text or f"default {shown(value)}" in text, (field, text)
            assert flat(flag_help(parser, VALIDATE_FLAGS[field])) in page
    # the defaults the review found wrong for --domain water
    assert "rope source_rope, water source_watering" in flag_help(parser, "--source-scenario")
    assert "rope 0.5j, water 5j+3" in flag_help(parser, "--phi")


def test_every_flag_says_what_it_does_and_its_default():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    missing = []
    for verb, p in sub.choices.items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            flag = f"{verb} {a.option_strings[0] if a.option_strings else a.dest}"
            text = a.help or ""
            if not text or text.startswith("("):
                missing.append(f"{flag}: no description")
            elif not (a.required or isinstance(a, argparse._StoreTrueAction)) and "default" not in text \
                    and "required" not in text:
                missing.append(f"{flag}: no default")
    assert not missing, missing


ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted(p for d in ("experiments", "benchmarks") for p in (ROOT / d).glob("*.py")
                 if "ArgumentParser(" in p.read_text())


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_a_scripts_help_shows_its_whole_docstring(script):
    """The scripts' docstrings are their manuals (commands, what is measured, where results go):
    --help shows all of it, laid out as written, not its first line cut mid-sentence."""
    import ast

    tree = ast.parse(script.read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, "attr", getattr(n.func, "id", None)) == "ArgumentParser"]
    assert calls, f"{script.name}: no ArgumentParser call"
    for call in calls:
        kw = {k.arg: k.value for k in call.keywords}
        assert isinstance(kw.get("description"), ast.Name) and kw["description"].id == "__doc__", \
            f"{script.name}: description is not the whole __doc__"
        assert getattr(kw.get("formatter_class"), "attr", None) == "RawDescriptionHelpFormatter", \
            f"{script.name}: --help would re-wrap the docstring"


def test_the_online_study_help_shows_both_studies_commands():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, str(ROOT / "experiments" / "online_study.py"), "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "**v3** (issue 26" in out and "--heldout-rope docs/results/online_rope_v3/heldout_bay2_seed2" in out
    assert "online_study.py status --study v3 --root /work/study/v3 --digests docs/results" in out


def cli_imports(argvs) -> tuple[list[dict], str]:
    """Run ``focus_drake.cli.main`` on each of ``argvs`` in turn in one fresh interpreter (each may
    exit 0 or 2); after each, what it had imported: ``{"heavy": the torch and pydrake modules (3
    at most), "verbs": the focus_drake.commands modules}``. Returns them and its stderr."""
    import json
    import subprocess
    import sys

    code = "\n".join([
        "import json, sys",
        "from focus_drake.cli import main",
        f"for argv in {list(argvs)!r}:",
        "    try:",
        "        main(argv)",
        "    except SystemExit as exc:",
        "        assert exc.code in (0, 2), (argv, exc.code)",
        "    heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'pydrake'))[:3]",
        "    verbs = sorted(m for m in sys.modules if m.startswith('focus_drake.commands.'))",
        "    print('IMPORTED', json.dumps({'heavy': heavy, 'verbs': verbs}), file=sys.stderr)",
    ])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    imported = [json.loads(line.split(" ", 1)[1]) for line in out.stderr.splitlines() if line.startswith("IMPORTED ")]
    assert len(imported) == len(argvs), out.stderr[-2000:]
    return imported, out.stderr


def test_a_command_line_imports_only_its_own_verbs_module():
    """`focus-drake --help`, a mistyped verb and a usage error of one verb build that verb's
    arguments only: no other verb's module, no torch and no pydrake (2.5 s of imports, every
    verb's, before focus_drake.cli.build_parser(verbs=...))."""
    from focus_drake.cli import VERBS

    imported, err = cli_imports([["--help"], ["nonsense"], ["collect", "--trajectories", "0"], ["online", "--help"]])
    last = imported[-1]
    assert last["heavy"] == [], last
    verbs = last["verbs"]
    assert "focus_drake.commands.collect" in verbs and "focus_drake.commands.online" in verbs, verbs
    for other, (module, _text) in VERBS.items():
        if other not in ("collect", "online"):
            assert module not in verbs, verbs
    # The usage error is still the verb's own one line.
    assert "focus-drake collect: error: the following arguments are required: --scenario" in err


def test_no_verbs_help_imports_torch_or_pydrake():
    """Every verb's --help is quick: none imports torch or pydrake to say its defaults
    (adapt and validate took 2.3-2.8 s, for the method names and the hidden layers, now in
    focus_drake.learning.defaults). One interpreter, the verbs in turn: the first to import one
    names itself."""
    from focus_drake.cli import VERBS

    verbs = sorted(VERBS)
    imported, _err = cli_imports([[verb, "--help"] for verb in verbs])
    assert [(verb, i["heavy"]) for verb, i in zip(verbs, imported)] == [(verb, []) for verb in verbs]


@pytest.mark.parametrize("verb", ["collect", "view", "plan"])
def test_the_scenario_flag_lists_the_shipped_scenes(verb):
    from focus_drake.paths import shipped_scenarios

    names = shipped_scenarios()
    assert {"source_rope", "target_rope_soft", "target_watering"} <= set(names), names
    text = flat(flag_help(verb_parser(verb), "--scenario"))
    assert ", ".join(names) in text, text


def test_the_top_level_help_has_no_markup():
    assert "``" not in build_parser(verbs=()).format_help()


def test_the_scenario_help_survives_a_broken_shipped_file(tmp_path, monkeypatch):
    import focus_drake.paths as paths

    (tmp_path / "good.yaml").write_text("domain: rope\n")
    (tmp_path / "broken.yaml").write_text("domain: [rope\n")
    (tmp_path / "block.yaml").write_text("length: 1.0\n")  # not a scene: not listed when all parse
    monkeypatch.setattr(paths, "scenarios_dir", lambda: tmp_path)
    assert paths.shipped_scenarios_text() == "block, broken, good"  # every file, so help still prints
    (tmp_path / "broken.yaml").unlink()
    assert paths.shipped_scenarios_text() == "good"
    # The answer is kept per process only while the files stay as they are: an edited file and
    # a new one are read again.
    (tmp_path / "good.yaml").write_text("length: 2.0\n")
    (tmp_path / "scene.yaml").write_text("domain: water\n")
    assert paths.shipped_scenarios() == ["scene"] and paths.shipped_scenarios_text() == "scene"


def test_sweep_has_no_single_method_or_seed_flag():
    """A sweep's runs take their method and seed from --methods and --seeds; online's --method
    and --seed would be set and then overwritten for every run (a new-user trial), so the sweep
    has none, and `--method` / `--seed` are argparse's abbreviations of --methods / --seeds."""
    parser = verb_parser("sweep")
    flags = {s for action in parser._actions for s in action.option_strings}
    assert {"--methods", "--seeds"} <= flags and not {"--method", "--seed"} & flags
    assert "--method" in {s for action in verb_parser("online")._actions for s in action.option_strings}
    args = parser.parse_args(["--root", "r", "--method", "all_data", "--seed", "3"])
    assert (args.methods, args.seeds) == ("all_data", "3")
