"""Render a finished validation run's report again, with the current report code, into a new file.

It reads the run's results.json and config.json; no statistic is computed again.

    python experiments/validation_report.py RUN_DIR --out FILE

For a run written before a report change: e.g. runs made with fewer baselines than the paper's
(``methods: [focus, low_initial_error]``), whose report.txt said HOLDS; the claim is read again
from what the run compared (``report.recorded_verdict``: its summary and ``diverged``). FILE must not exist; the run folder is
not written.
"""

import argparse
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--out", required=True, help="the new report file (must not exist)")
    args = p.parse_args(argv)
    from focus_drake.data import atomic_write_bytes
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.report import claim_words, format_report, recorded_verdict

    run, out = Path(args.run_dir), Path(args.out)
    for name in ("results.json", "config.json"):
        if not (run / name).is_file():
            print(f"validation_report: {run}: no {name} (not a finished validation run)", file=sys.stderr)
            return 2
    if out.exists():
        print(f"validation_report: --out: {out} exists; give a new file (nothing is overwritten)", file=sys.stderr)
        return 2
    if not out.parent.is_dir():
        print(f"validation_report: --out: the folder {out.parent} does not exist", file=sys.stderr)
        return 2
    results = json.loads((run / "results.json").read_text())
    results["claim_holds"] = recorded_verdict(results)
    config = ValidationConfig.from_file(run / "config.json")
    atomic_write_bytes(out, format_report(results, config).encode())
    print(f"{out}: claim {claim_words(results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
