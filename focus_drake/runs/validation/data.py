"""The offline validation's datasets: the given folders or collected ones, and the held-out
free-space validation set."""

from pathlib import Path

import numpy as np

from focus_drake.errors import DataError
from focus_drake.runs.validation.config import ValidationConfig, dataset_plan


def _collect(scenario, n, out_dir, seed, actions, progress) -> str:
    from focus_drake.runs.collect import collect_dataset

    collect_dataset(scenario, n, out_dir, seed=seed, actions_per_trajectory=actions,
                    progress=progress, resume=True)
    return str(out_dir)


def prepare_datasets(config: ValidationConfig, run_dir: Path, progress: bool = True) -> dict:
    """The three dataset folders (None: not needed), as :func:`dataset_plan` says, collecting
    those not given into ``run_dir/data``."""
    data = run_dir / "data"
    folders = {}
    for key, how in dataset_plan(config).items():
        if how is None or how[0] == "given":
            folders[key] = None if how is None else how[1]
        else:
            _, scenario, n, seed = how
            folders[key] = _collect(scenario, n, data / key, seed, config.actions_per_trajectory, progress)
    if folders["target_train"] and folders["target_validation"] and \
            Path(folders["target_train"]).resolve() == Path(folders["target_validation"]).resolve():
        raise DataError("the target validation data must come from trajectories not used for "
                         "training: give two different folders")
    return folders


def validation_set(transitions, limit: int | None, seed: int):
    """(free-space (contact == False), executed transitions, at most ``limit`` of them; how many
    there were before the limit)."""
    from focus_drake.learning.rollouts import usable_mask

    keep = np.flatnonzero(~np.asarray(transitions.contact, bool) & usable_mask(transitions))
    available = int(keep.size)
    if limit is not None and keep.size > limit:
        keep = np.sort(np.random.default_rng(seed).choice(keep, size=limit, replace=False))
    if keep.size == 0:
        raise DataError("the target validation data has no free-space (contact == False) transitions")
    return transitions.subset(keep), available


def dataset_summary(folder) -> dict:
    """What a dataset folder the run used holds, from its manifest: {"folder", "scenario",
    "trajectories", "seed", "actions_per_trajectory"} (None where the manifest does not say)."""
    from focus_drake.data import read_manifest

    m = read_manifest(folder)
    return {"folder": str(folder), "scenario": m.get("scenario_name") or m.get("scenario"),
            "trajectories": m.get("trajectories"), "seed": m.get("seed"),
            "actions_per_trajectory": m.get("actions_per_trajectory")}


def figure_scene(validation: dict | None, config) -> str:
    """The figures' note on the data: the validation data's scene, the seeds, and --small."""
    scene = (validation or {}).get("scenario") or config.target_scenario
    n = len(config.seeds)
    note = f"{scene}, {n} seed{'s' if n != 1 else ''}"
    return note + (", --small run: not a result" if config.small else "")
