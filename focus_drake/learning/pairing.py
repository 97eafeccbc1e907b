"""Which dynamics model an MDE was trained for: the model's fingerprint and the pairing check.

An MDE predicts the error of ONE dynamics model (its labels are that model's errors,
:mod:`focus_drake.learning.mde.dataset`). Planned with another model, its d_hat means nothing:
a fine-tuned model's errors are not the source model's. So every MDE checkpoint records the
fingerprint of the model it was trained with (:meth:`ModelDeviationEstimator.record_dynamics`,
field ``dynamics`` of the checkpoint), and whatever pairs an MDE with a dynamics model
(``plan --mde``, ``RRTPlannerSystem``, ``ModelDeviationEstimatorSystem(dynamics=...)``, the
online run folders) calls :func:`check_pairing`, which refuses a mismatch in one line naming
both models. ``allow_mismatch`` (``--allow-mde-mismatch``, ``allow_mde_mismatch=True``) is the
override for experiments that pair on purpose (an MDE of iteration i with the model of i+1).

The fingerprint (:func:`dynamics_fingerprint`) is a sha256 over the domain's name, the model's
config and every tensor of its ``state_dict`` (name, dtype, shape, bytes), in name order: the
same weights give the same fingerprint whichever file or process they come from; one changed
weight (a fine-tune step) gives another. The checkpoint's metadata (gamma / d_max, history) is
left out: it does not change what the model predicts.

MDE checkpoints written before the field existed (the benchmark pairs of ``models/benchmark``,
byte-for-byte copies of a study's files whose sha256 the README lists; run folders of the
frozen study checkouts) record no fingerprint. They are accepted with one warning line per
file saying so and how to record it (:func:`check_pairing`'s ``unrecorded="warn"``), not
refused: refusing would break the benchmarks and the reports on every existing run folder,
and re-saving the benchmark files would change the bytes their README pins. A run folder's
own pairing (``mde_III.pt`` beside ``dynamics_III.pt``) is by construction; there an
unrecorded fingerprint is accepted without a warning (``unrecorded="accept"``).

Plain torch; no Drake.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from focus_drake.errors import UserError, warn

FINGERPRINT_PREFIX = "sha256:"
# hex digits shown in messages (the whole digest is stored)
SHOWN_DIGITS = 12


class MDEPairingError(UserError, ValueError):
    """An MDE used with a dynamics model other than the one it was trained with."""


def dynamics_fingerprint(model) -> str:
    """``"sha256:<64 hex>"`` of a dynamics model (a torch module with ``domain`` and
    ``config``): domain name, config and every ``state_dict`` tensor in name order."""
    digest = hashlib.sha256()
    domain = getattr(getattr(model, "domain", None), "name", None)
    config = model.config.to_dict() if hasattr(getattr(model, "config", None), "to_dict") else None
    digest.update(json.dumps({"domain": domain, "config": config}, sort_keys=True).encode())
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"\0{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        # bytes of the tensor's storage (a view of its own elements after contiguous())
        digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return FINGERPRINT_PREFIX + digest.hexdigest()


def is_fingerprintable(dynamics) -> bool:
    """Whether ``dynamics`` is a model :func:`dynamics_fingerprint` can read (a torch module
    with a ``domain``): a plain predict function is not, and is not checked."""
    return isinstance(dynamics, torch.nn.Module) and hasattr(dynamics, "domain")


def dynamics_label(model, file_name_only: bool = False) -> str:
    """How messages name a dynamics model: a shipped model's name (``source_rope``), the file
    it was loaded from (``file_name_only``: its name without the folder), or "an unsaved
    model"."""
    path = getattr(model, "checkpoint_path", None)
    if not path:
        return "an unsaved model"
    return shipped_name(path) or (Path(path).name if file_name_only else str(path))


def recorded_label(model) -> str:
    """How an MDE checkpoint names the model it was trained with: a shipped model's name, or
    the file name alone (``dynamics_003.pt``), so that a checkpoint's content does not depend on
    where its folder is; the fingerprint is what is checked."""
    return dynamics_label(model, file_name_only=True)


def shipped_name(path) -> str | None:
    """``source_rope`` for ``models/pretrained/source_rope.pt`` (a shipped checkpoint), else
    None."""
    from focus_drake.paths import pretrained_dir

    path = Path(path)
    try:
        if path.resolve().parent == pretrained_dir().resolve():
            return path.stem
    except FileNotFoundError:  # no models folder: nothing is shipped
        pass
    return None


def short(fingerprint: str | None) -> str:
    """The first digits of a fingerprint, for messages."""
    if not fingerprint:
        return "none"
    return fingerprint.removeprefix(FINGERPRINT_PREFIX)[:SHOWN_DIGITS]


def _warned() -> set:
    return _warned.__dict__.setdefault("keys", set())


def check_pairing(mde, dynamics, *, allow_mismatch: bool = False, mde_label: str | None = None,
                  dynamics_label_text: str | None = None, unrecorded: str = "warn",
                  override: str | None = "allow_mde_mismatch=True") -> bool:
    """Refuse ``mde`` with a ``dynamics`` model it was not trained with: MDEPairingError, one
    line naming both models and their fingerprints and ``override`` (how to pass the check:
    ``--allow-mde-mismatch`` on the command line; None: there is none to name). Returns whether the pair was checked and
    fits (False: not checked, or a mismatch let through by ``allow_mismatch``).

    ``dynamics`` that is no fingerprintable model (a predict function) is not checked. An MDE
    loaded from a file that records no fingerprint (written before pairing was recorded):
    ``unrecorded`` "warn" (one warning line per file) or "accept" (silently; a run folder's own
    pair); one built in this process without :meth:`record_dynamics` is not checked. ``mde_label``,
    ``dynamics_label_text``: how the line names them (default: "MDE " and the MDE's shipped
    name or file; the model's shipped name or file)."""
    if unrecorded not in ("warn", "accept"):
        raise ValueError(f"unrecorded must be 'warn' or 'accept', got {unrecorded!r}")
    if mde is None or not is_fingerprintable(dynamics):
        return False
    mde_text = mde_label or f"MDE {mde.label()}"
    dyn_text = dynamics_label_text or dynamics_label(dynamics)
    recorded = getattr(mde, "dynamics_fingerprint", None)
    if not recorded:
        key = ("unrecorded", mde_text)
        # an MDE built and trained in this process (no file) has nothing to warn about
        loaded = bool(getattr(mde, "checkpoint_path", None))
        if unrecorded == "warn" and loaded and key not in _warned():
            _warned().add(key)
            warn(f"{mde_text} records no fingerprint of the dynamics model it was trained with "
                 f"(saved before pairing was recorded): its pairing with {dyn_text} is not checked; "
                 f"to record it, load the MDE, call record_dynamics(model) with its model and save")
        return False
    have = dynamics_fingerprint(dynamics)
    if have == recorded:
        return True
    trained = getattr(mde, "dynamics_name", None) or "a model"
    line = (f"{mde_text}: trained with dynamics {trained} (fingerprint {short(recorded)}), "
            f"not with {dyn_text} (fingerprint {short(have)}): its predicted errors are another "
            f"model's; pair it with its own model"
            + (f", or pass {override} for an experiment" if override else ""))
    if not allow_mismatch:
        raise MDEPairingError(line)
    key = ("mismatch", mde_text, have)
    if key not in _warned():
        _warned().add(key)
        warn(line.split(": its predicted")[0] + f" (accepted: {override})")
    return False
