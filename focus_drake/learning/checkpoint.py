"""Dynamics-model checkpoints: weights, normalisers, config, domain, shapes and versions.

A checkpoint is a ``torch.save`` of a plain dict (loaded with ``weights_only=True``, so loading
runs no pickled code)::

    format           "focus_drake.dynamics"
    format_version   1
    domain           "rope"
    domain_parameters  the domain's parameters (state layout, model-error distance and its
                     weights, goal test; not gamma / d_max, which are in ``metadata``)
    config           DynamicsConfig as a dict (hidden sizes, activation)
    shapes           state_dim, action_dim, input_dim, output_dim, hidden
    state_dict       the model's weights and its normaliser buffers
    versions         package versions that wrote it
    metadata         free-form, JSON-like (training config, history summary, data folders);
                     ``metadata["thresholds"]``: calibrated gamma / d_max with their provenance
                     (focus_drake.learning.thresholds), carried over to fine-tuned models

``path`` may also be the bare name of a shipped model (``source_rope``, resolved by
:func:`focus_drake.paths.resolve_model_path` to ``models/pretrained/source_rope.pt``).

Loading checks the format, the domain (if one is asked for), the domain's parameters and every
shape against the domain before touching the weights, and names the file and the field that
disagree: a model trained with one model-error distance (say water distance weights 1, 1, 1, 0.5,
0.5) is refused by a domain with another, instead of being fine-tuned or planned with silently
different distances. A checkpoint from before ``domain_parameters`` existed is taken to have been
written with the domain's default parameters (the only ones the code could rebuild then); loading
one into a domain with other parameters warns that this cannot be checked.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import torch

from focus_drake.data import atomic_write_bytes, package_versions
from focus_drake.domains.base import Domain, get_domain
from focus_drake.errors import MissingInputError, UserError, warn
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel

FORMAT = "focus_drake.dynamics"
FORMAT_VERSION = 1


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be used where it was asked for (names file and field)."""


def _plain(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def domain_parameters(domain: Domain) -> dict:
    """The parameters of ``domain`` that a checkpoint stores (:meth:`Domain.parameters`)."""
    return domain.parameters()


def _warned_paths() -> set:
    return _warned_paths.__dict__.setdefault("paths", set())


def _domain_for(path, stored_name: str, stored: dict | None, domain: Domain | None) -> Domain:
    """The domain to load a checkpoint into: ``domain`` if given (refused, naming the field, if
    its parameters differ from the stored ones), else the stored name's domain with the stored
    parameters."""
    default = checkpoint_domain(path, stored_name)
    if stored is None:  # written before checkpoints stored the domain's parameters
        if domain is not None and domain_parameters(domain) != domain_parameters(default):
            if str(path) not in _warned_paths():
                _warned_paths().add(str(path))
                warn(f"{path}: the checkpoint stores no domain parameters (written before they were "
                     f"recorded); it is assumed to fit the {domain.name} domain's non-default "
                     f"parameters, which cannot be checked")
        return domain if domain is not None else default
    if domain is None:
        try:
            return default.with_parameters(stored)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: field 'domain_parameters': {exc}") from None
    wanted = domain_parameters(domain)
    for key in sorted(set(stored) | set(wanted)):
        if stored.get(key) != wanted.get(key):
            raise CheckpointError(
                f"{path}: field 'domain_parameters.{key}' is {stored.get(key)} but the {domain.name} "
                f"domain it is loaded into has {wanted.get(key)}")
    return domain


def checkpoint_domain(where, name) -> Domain:
    """The domain a checkpoint's field 'domain' names (CheckpointError naming ``where`` and the
    field for a name no domain has)."""
    from focus_drake.errors import UnknownDomainError

    try:
        return get_domain(name)
    except UnknownDomainError as exc:
        raise CheckpointError(f"{where}: field 'domain': {exc}") from None


def save_dynamics(model: DynamicsModel, path: str | Path, metadata: dict | None = None) -> Path:
    """Write ``model`` to ``path`` (atomically: temporary file then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = dict(metadata or {})
    if "thresholds" not in metadata and getattr(model, "thresholds", None):
        metadata["thresholds"] = model.thresholds  # a fine-tuned model keeps the source's
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "domain": model.domain.name,
        "domain_parameters": domain_parameters(model.domain),
        "config": model.config.to_dict(),
        "shapes": model.shapes,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "versions": package_versions(),
        # JSON round trip: only plain types, which weights_only loading accepts
        "metadata": json.loads(json.dumps(metadata or {}, default=_plain)),
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    # the model is now this file's: an MDE paired with it names it so (learning.pairing)
    model.checkpoint_path = str(path)
    return path


# What each checkpoint format is, in words (the MDE's format is focus_drake.learning.mde.estimator's
# CHECKPOINT_FORMAT; tests check that the two agree).
KINDS = {FORMAT: "a dynamics checkpoint", "focus_drake.mde": "an MDE checkpoint"}


def unreadable_reason(path: Path, exc: BaseException) -> str:
    """Why ``torch.load`` could not read ``path``, in words (not torch's own text)."""
    import pickle

    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as err:
        return f"cannot be read ({err.strerror or err})"
    if not head:
        return "an empty file"
    # torch says "weights only" of any file it cannot unpickle, a text file too: only a torch
    # zip or a pickle holds Python objects
    if (isinstance(exc, pickle.UnpicklingError) and "weights only" in str(exc).lower()
            and head.startswith((b"PK", b"\x80"))):
        return ("a torch file holding Python objects (e.g. a whole pickled model), not the plain "
                "dict of a focus-drake checkpoint")
    if head.startswith(b"PK"):
        return "a zip file that torch cannot read: truncated, or not written by torch.save"
    return "not a file written by torch.save"


def checkpoint_kind(payload) -> str | None:
    """``"a dynamics checkpoint"``, ``"an MDE checkpoint"``, or None for anything else."""
    return KINDS.get(payload.get("format")) if isinstance(payload, dict) else None


def not_a_checkpoint(path, payload, expected: str) -> CheckpointError:
    """The error for a readable torch file that is not ``expected`` (a KINDS value): another
    focus-drake checkpoint kind, or no focus-drake checkpoint at all."""
    kind = checkpoint_kind(payload)
    if kind is not None:
        return CheckpointError(f"{path}: {kind}, expected {expected}")
    what = (f"a torch file of a {type(payload).__name__}" if not isinstance(payload, dict) else
            "a torch file without focus-drake's 'format' field")
    return CheckpointError(f"{path}: not a focus-drake checkpoint ({what})")


def check_fields(where: str, payload: dict, fields: dict) -> None:
    """Refuse a checkpoint dict that lacks a field of ``fields`` (name: the accepted type or
    tuple of types; a field that may be absent lists ``type(None)`` and counts absent as None)
    or holds another type: :class:`CheckpointError` ``"{where}: field 'x' is missing"`` or
    ``"... field 'x' is a str, expected a dict or None"``. ``where`` names the file."""
    for key, types in fields.items():
        types = types if isinstance(types, tuple) else (types,)
        value = payload.get(key)
        if key not in payload and type(None) not in types:
            raise CheckpointError(f"{where}: field '{key}' is missing")
        if not isinstance(value, types):
            names = " or ".join(_a("None" if t is type(None) else t.__name__) for t in types)
            raise CheckpointError(f"{where}: field '{key}' is {_a(type(value).__name__)}, "
                                  f"expected {names}")


def _a(name: str) -> str:
    return name if name == "None" else f"{'an' if name[0] in 'aeiou' else 'a'} {name}"


def load_weights(where: str, module: torch.nn.Module, state_dict: dict, field: str = "state_dict"
                 ) -> None:
    """``module.load_state_dict(state_dict)`` after checking, in one line naming ``field``,
    that the keys and shapes fit (the first missing, unexpected and mis-sized key and how many
    of each), instead of torch's multi-line "Error(s) in loading state_dict" text."""
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state_dict.items()):
        raise CheckpointError(f"{where}: field '{field}' must map names to tensors")
    wanted = module.state_dict()
    missing = [k for k in wanted if k not in state_dict]
    unexpected = [k for k in state_dict if k not in wanted]
    missized = [k for k in wanted if k in state_dict
                and tuple(state_dict[k].shape) != tuple(wanted[k].shape)]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key{'s' * (len(missing) > 1)} "
                        f"(first '{missing[0]}')")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key{'s' * (len(unexpected) > 1)} "
                        f"(first '{unexpected[0]}')")
    if missized:
        k = missized[0]
        problems.append(f"{len(missized)} mis-sized key{'s' * (len(missized) > 1)} (first '{k}': "
                        f"{tuple(state_dict[k].shape)} in the file, the model needs "
                        f"{tuple(wanted[k].shape)})")
    if problems:
        raise CheckpointError(f"{where}: field '{field}' does not fit the model: "
                              + ", ".join(problems))
    try:
        module.load_state_dict(state_dict)
    except RuntimeError as exc:  # names and shapes fit: a tensor torch cannot copy (its dtype)
        raise CheckpointError(f"{where}: field '{field}' holds tensors that cannot be copied "
                              f"into the model's (dtypes "
                              f"{sorted({str(v.dtype) for v in state_dict.values()})})") from exc


def load_payload(path: Path, what: str = "checkpoint"):
    """``torch.load`` of a checkpoint file (CPU, weights only) with errors naming the file (a
    file torch cannot read: "not a focus-drake checkpoint" and why, without torch's text).
    Every call reads the file: code that has the model already is handed it (a command's
    check loads each checkpoint the user named, and the command uses that model)."""
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"{what} not found: {path}")
    if path.is_dir():
        raise MissingInputError(f"{what} {path}: is a folder, expected a file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - name the file whatever torch raised
        raise CheckpointError(f"{path}: not a focus-drake checkpoint "
                              f"({unreadable_reason(path, exc)})") from exc


def read_checkpoint(path: str | Path, payload=None) -> dict:
    """The raw checkpoint dict, with its format checked (``path``: a file or a shipped name;
    ``payload``: its contents, already read by :func:`load_payload`)."""
    from focus_drake.paths import resolve_model_path

    path = resolve_model_path(path)
    payload = load_payload(path, "checkpoint") if payload is None else payload
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise not_a_checkpoint(path, payload, KINDS[FORMAT])
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: field 'format_version' is {payload.get('format_version')}, this code reads "
            f"version {FORMAT_VERSION}"
        )
    return payload


def load_dynamics(path: str | Path, domain: Domain | str | None = None,
                  hidden: tuple[int, ...] | None = None, payload=None) -> DynamicsModel:
    """Load a dynamics model; with ``domain`` (or ``hidden``) given, refuse one that differs.
    ``payload``: the file's contents if already read (:func:`load_payload`), else it is read.

    Raises :class:`CheckpointError` naming the file and the field (``domain``,
    ``shapes.state_dim``, ``shapes.hidden``, ...) that does not match.
    """
    from focus_drake.paths import resolve_model_path

    path = resolve_model_path(path)
    payload = read_checkpoint(path, payload)
    stored_domain = payload.get("domain")
    if domain is not None:
        wanted = domain if isinstance(domain, str) else domain.name
        if stored_domain != wanted:
            raise CheckpointError(
                f"{path}: field 'domain' is '{stored_domain}' but a '{wanted}' model was asked for"
            )
    check_fields(str(path), payload, {"domain": str, "config": dict, "state_dict": dict,
                                      "shapes": (dict, type(None)),
                                      "domain_parameters": (dict, type(None)),
                                      "metadata": (dict, type(None)),
                                      "versions": (dict, type(None))})
    dom = _domain_for(path, stored_domain, payload.get("domain_parameters"),
                      domain if isinstance(domain, Domain) else None)
    unknown = sorted(set(payload["config"]) - set(DynamicsConfig.__dataclass_fields__))
    if unknown:
        raise CheckpointError(f"{path}: field 'config' has unknown keys {unknown}")
    try:
        config = DynamicsConfig(**payload["config"])
        config.check_domain(dom)  # the checks DynamicsModel(dom, config) would make
    except (TypeError, ValueError) as exc:  # a value of the wrong type, out of range, of another domain
        raise CheckpointError(f"{path}: field 'config': {exc}") from None
    shapes = payload.get("shapes") or {}
    expected = {
        "state_dim": dom.state_dim,
        "action_dim": dom.action_dim,
        "input_dim": dom.state_dim + dom.action_dim,
        "output_dim": dom.state_dim,
        "hidden": list(config.hidden) if hidden is None else [int(h) for h in hidden],
    }
    for key, value in expected.items():
        got = shapes.get(key)
        if got != value:
            raise CheckpointError(
                f"{path}: field 'shapes.{key}' is {got} but the {dom.name} domain"
                f"{' and requested architecture' if key == 'hidden' else ''} needs {value}"
            )
    model = DynamicsModel(dom, config)
    load_weights(str(path), model, payload["state_dict"])
    model.eval()
    model.checkpoint_metadata = payload.get("metadata") or {}
    model.checkpoint_versions = payload.get("versions") or {}
    model.checkpoint_path = str(path)
    thresholds = model.checkpoint_metadata.get("thresholds")
    model.thresholds = thresholds if isinstance(thresholds, dict) and "gamma" in thresholds else None
    return model
