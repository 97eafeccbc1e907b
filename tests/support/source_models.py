"""A small rope dynamics model pre-trained for real on a small source_rope dataset."""

from __future__ import annotations

from pathlib import Path


def small_source_model(root: Path, trajectories: int = 2, actions: int = 5, hidden=(32, 32),
                       epochs: int = 2) -> Path:
    """Collect ``root/source`` and write the model pre-trained on it to ``root/pretrained.pt``."""
    import torch

    from focus_drake.runs.collect import collect_dataset
    from focus_drake.data import load_transitions
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
    from focus_drake.learning.trainer import pretrain, pretrain_config

    torch.set_num_threads(1)
    collect_dataset("source_rope", trajectories, root / "source", seed=0, actions_per_trajectory=actions,
                    progress=False)
    domain = get_domain("rope")
    model = DynamicsModel(domain, DynamicsConfig(hidden=hidden))
    pretrain(model, load_transitions(root / "source"), domain, pretrain_config(epochs=epochs))
    save_dynamics(model, root / "pretrained.pt")
    return root / "pretrained.pt"
