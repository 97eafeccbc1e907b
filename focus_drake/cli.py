"""The ``focus-drake`` command line: ``focus-drake <verb> --help`` for each verb.

Each verb lives in its own module under ``focus_drake.commands`` with ``add_arguments(parser)``
and ``run(args) -> int``; a command line builds only its own verb's arguments (its module's
``add_arguments``, which may import torch for a default), so ``focus-drake --help``, a mistyped
verb and a verb's usage error import no other verb's module.

User errors (a bad file, field, path, number; see focus_drake.errors.UserError) are one line
on stderr, ``focus-drake VERB: message``, and exit code 2; every value is checked before the
verb starts work (focus_drake.commands.arguments). An OS error of the machine (a full disk, a
read-only mount: focus_drake.errors.MACHINE_ERRNOS) is one line naming the file and the errno's
meaning, exit code 2 too. Internal errors keep their traceback. Ctrl-C
is one line too, ``focus-drake VERB: interrupted; <what continues the work>`` (a verb's
``resume_hint(args)``), exit code 130, a second Ctrl-C during the clean-up included; SIGTERM
the same, ``terminated (SIGTERM)``, exit code 143; worker
processes leave SIGINT to their parent, which ends them (focus_drake.interrupts,
focus_drake.locks.exit_with_parent). A checkpoint the checks loaded is handed to the verb
as the loaded model (``args.checked_models``), which the verb uses instead of reading the
file again (worker processes read their own).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

# verb -> (module, one-line help)
VERBS = {
    "collect": ("focus_drake.commands.collect", "collect random-action transitions in a scene"),
    "view": ("focus_drake.commands.view", "live Meshcat of a scene, an HTML replay, or the replay of a recorded episode (--run)"),
    "pretrain": ("focus_drake.commands.pretrain", "pre-train the dynamics model on source data"),
    "adapt": ("focus_drake.commands.adapt", "fine-tune a dynamics model on target data (focus, all_data, low_initial_error)"),
    "validate": ("focus_drake.commands.validate", "offline validation of the adaptation methods (paper Fig. 3, Fig. 7)"),
    "plan": ("focus_drake.commands.plan", "plan and execute one episode in a scene, recorded in Meshcat"),
    "online": ("focus_drake.commands.online", "the FOCUS online-learning loop"),
    "evaluate": ("focus_drake.commands.evaluate", "evaluate the frozen models of an online run"),
    "sweep": ("focus_drake.commands.sweep", "run methods x seeds of the online loop and gather the results"),
    "demo": ("focus_drake.commands.demo", "the whole pipeline in miniature"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (``focus-drake collect: error: ...``)."""

    def error(self, message):
        from focus_drake.errors import one_line

        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def build_parser(verbs=None) -> argparse.ArgumentParser:
    """The command line's parser, with the arguments of ``verbs`` (None: every verb's); the
    other verbs are listed (``focus-drake --help``) without their arguments."""
    parser = _Parser(prog="focus-drake", description=__doc__.splitlines()[0].replace("``", ""))
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    verbs = None if verbs is None else set(verbs)
    for verb, (module, text) in VERBS.items():
        p = sub.add_parser(verb, help=text, description=text)
        p.set_defaults(_module=module)
        if verbs is None or verb in verbs:
            importlib.import_module(module).add_arguments(p)
    return parser


class _WarningsOnly:
    """A logging filter that lets WARNING and above through."""

    def filter(self, record) -> bool:
        import logging

        return record.levelno >= logging.WARNING


def main(argv: list[str] | None = None) -> int:
    """Run one verb; ``argv`` None is the process's own command line (the console script,
    ``python -m focus_drake``), which after a Ctrl-C keeps ignoring SIGINT until it exits."""
    from focus_drake.interrupts import ctrl_c_once

    parsed = []  # the verb's arguments once parsed, for the line after Ctrl-C
    # Ctrl-C: a second SIGINT in quick succession (a user pressing twice) neither interrupts the
    # clean-up the first one started nor, once the line is out, kills the process during the
    # interpreter's shut-down, where SIGINT has its default action again (exit status -2 after
    # the one line: the race of issue 27). See focus_drake.interrupts.
    # Set for the command and the processes it starts (_main); restored after, so that a
    # caller of main() in its own process (a notebook, a test) keeps Drake's logging after it.
    quiet_before = os.environ.get(QUIET_DRAKE_INFO_ENV)
    with ctrl_c_once(keep_ignoring=argv is None) as ctrl_c:
        try:
            return _main(sys.argv[1:] if argv is None else argv, parsed)
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM: one line, the files as they are (every
            ctrl_c.handled = True  # write is atomic); another Ctrl-C now changes nothing
            return _interrupted(parsed[0] if parsed else None, ctrl_c.signum)
        except Exception:
            if ctrl_c.pressed:  # the interrupt turned into another error by a library (pydrake's
                ctrl_c.handled = True  # import: ImportError)
                return _interrupted(parsed[0] if parsed else None, ctrl_c.signum)
            raise
        finally:
            if quiet_before is None:
                os.environ.pop(QUIET_DRAKE_INFO_ENV, None)
            else:
                os.environ[QUIET_DRAKE_INFO_ENV] = quiet_before


# focus_drake.rope.systems.bimanual_controller.QUIET_DRAKE_INFO_ENV (not imported: pydrake)
QUIET_DRAKE_INFO_ENV = "FOCUS_DRAKE_QUIET_DRAKE_INFO"


def _main(argv: list[str], parsed: list) -> int:
    import logging

    # Drake's INFO lines (Meshcat's URL aside, printed by the verbs) are noise on the console.
    # A filter, not only the level: importing pydrake later resets the "drake" logger's level
    # to INFO.
    drake_logger = logging.getLogger("drake")
    drake_logger.setLevel(logging.WARNING)
    if not any(isinstance(f, _WarningsOnly) for f in drake_logger.filters):
        drake_logger.addFilter(_WarningsOnly())
    # ... and in the processes the command starts (workers build target stations too); the
    # library leaves Drake's logging alone elsewhere (rope.systems.bimanual_controller)
    os.environ[QUIET_DRAKE_INFO_ENV] = "1"  # until main() returns
    from focus_drake.errors import UserError, one_line

    # The verb is the first word (focus-drake has no option of its own but --help).
    parser = build_parser(verbs=argv[:1])
    args = parser.parse_args(argv)
    if not args.verb:
        parser.print_help()
        return 2
    parsed.append(args)
    from focus_drake.threads import use_thread_policy

    try:
        use_thread_policy()  # one torch thread per process (docs/threads.md)
    except ValueError as exc:
        print(f"focus-drake: {exc}", file=sys.stderr)
        return 2
    try:
        from focus_drake.commands.arguments import check_args

        check_args(args)  # every value, before any work; the models it loaded: args.checked_models
        return int(importlib.import_module(args._module).run(args) or 0)
    except UserError as exc:
        print(f"focus-drake {args.verb}: {one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine's (a full disk, a read-only mount): one line too
        from focus_drake.errors import os_error_line

        if os_error_line(exc) is None:
            raise
        print(f"focus-drake {args.verb}: {os_error_line(exc)}", file=sys.stderr)
        return 2


def _interrupted(args, signum=signal.SIGINT) -> int:
    """The one line after Ctrl-C or SIGTERM (what continues the work, when the verb says),
    exit code 130 or 143."""
    from focus_drake.interrupts import exit_code, stop_words

    _close_progress_bars()  # drawn now, not again after the line at exit
    if args is None:
        print(f"focus-drake: {stop_words(signum)}", file=sys.stderr, flush=True)
        return exit_code(signum)
    hint = getattr(importlib.import_module(args._module), "resume_hint", None)
    print(f"focus-drake {args.verb}: {stop_words(signum)}" + (f"; {hint(args)}" if hint else ""),
          file=sys.stderr, flush=True)
    return exit_code(signum)


def _close_progress_bars() -> None:
    """Close the tqdm bars an interrupted verb left open."""
    tqdm = getattr(sys.modules.get("tqdm"), "tqdm", None)
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


if __name__ == "__main__":
    sys.exit(main())
