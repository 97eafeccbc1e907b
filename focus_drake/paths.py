"""Where the shipped models and scenario files are.

In a source checkout (or an editable install) they are the top-level ``models/`` and
``diagrams/`` folders. A non-editable wheel ships them as the data packages
``focus_drake.models`` and ``focus_drake.scenarios``; both cases resolve here.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parent.parent


def _resolve(package: str, repo_folder: str) -> Path:
    checkout = _REPO_ROOT / repo_folder
    if (checkout / ".focus_drake_data").exists():
        return checkout
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        for location in spec.submodule_search_locations:
            candidate = Path(location)
            if (candidate / ".focus_drake_data").exists():
                return candidate
    raise FileNotFoundError(
        f"cannot find the focus_drake '{repo_folder}' folder: looked in {checkout} and in the "
        f"installed package {package}; reinstall focus_drake"
    )


def models_dir() -> Path:
    """The folder holding package.xml and every robot, rope and scene model."""
    return _resolve("focus_drake.models", "models")


def scenarios_dir() -> Path:
    """The folder holding the shipped scenario YAML files (``diagrams/`` in the repository)."""
    return _resolve("focus_drake.scenarios", "diagrams")


_SHIPPED: dict[tuple, list[str]] = {}  # shipped_scenarios' answers, by the files' names, sizes and times


def shipped_scenarios() -> list[str]:
    """Names of the shipped scenarios (``source_rope``, ``target_watering``, ...): the YAML files
    of :func:`scenarios_dir` that are whole scenes, i.e. state their ``domain:``. Other files
    there are blocks that scenarios reuse (``target_rope_parameters.yaml``: a RopeConfig).

    Parsed once per process while the files stay as they are: a command asks up to three times,
    and parsing them takes PyYAML about 50 ms here, idle (benchmarks/startup.py)."""
    from focus_drake.checks.fields import load_yaml

    paths = sorted(scenarios_dir().glob("*.yaml"))
    key = tuple((str(p), st.st_size, st.st_mtime_ns) for p in paths for st in [p.stat()])
    if key not in _SHIPPED:
        names = []
        for path in paths:
            # A shipped file that does not parse is a broken package: raised, not hidden from the list.
            data = load_yaml(path.read_text())
            if isinstance(data, dict) and "domain" in data:
                names.append(path.stem)
        _SHIPPED[key] = names
    return list(_SHIPPED[key])


def shipped_scenarios_text() -> str:
    """The shipped scenarios' names for a ``--help`` line (``source_rope, ...``): every YAML
    file's name if one does not parse (help still prints; the command using it says what is
    wrong with the file)."""
    import yaml

    try:
        return ", ".join(shipped_scenarios())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):  # a broken shipped file: the check of --scenario names it
        return ", ".join(p.stem for p in sorted(scenarios_dir().glob("*.yaml")))


def resolve_scenario_path(path: str | Path) -> Path:
    """A scenario file given as a path, or as the name of a shipped one (``source_rope``)."""
    candidate = Path(path)
    if candidate.exists():
        return candidate
    if _in_link_loop(candidate):
        raise FileNotFoundError(f"scenario file {path}: a loop of symbolic links (ELOOP)")
    for name in (candidate.name, candidate.name + ".yaml"):
        shipped = scenarios_dir() / name
        if shipped.exists():
            return shipped
    raise FileNotFoundError(f"scenario file not found: {path}")


def _in_link_loop(path: Path) -> bool:
    import errno
    import os

    try:
        os.stat(path)
    except OSError as exc:
        return exc.errno == errno.ELOOP
    return False


PRETRAINED_FOLDER = "pretrained"


def pretrained_dir() -> Path:
    """The folder of the shipped pre-trained dynamics models (``models/pretrained/``)."""
    return models_dir() / PRETRAINED_FOLDER


def known_pretrained() -> list[str]:
    """Names of the shipped checkpoints: the pre-trained dynamics models (``source_rope``,
    ``source_watering``) and the MDEs trained for one (``bay_rope_mde``: an MDE's name ends in
    ``_mde``)."""
    try:
        return sorted(p.stem for p in pretrained_dir().glob("*.pt"))
    except FileNotFoundError:
        return []


def is_model_name(text) -> bool:
    """A bare name (no folder, no suffix): ``source_rope``, not ``runs/m.pt`` or ``m.pt``."""
    text = str(text)
    return bool(text) and "/" not in text and "\\" not in text and Path(text).suffix == ""


def resolve_model_path(path_or_name) -> Path:
    """A checkpoint given as a path, or as the bare name of a shipped model.

    ``source_rope`` -> ``models/pretrained/source_rope.pt``. An existing path always wins.
    Raises FileNotFoundError with one line naming the shipped models when neither exists."""
    candidate = Path(str(path_or_name))
    if candidate.exists():
        return candidate
    if is_model_name(path_or_name):
        shipped = pretrained_dir() / f"{candidate.name}.pt"
        if shipped.exists():
            return shipped
        known = known_pretrained()
        mdes = [k for k in known if k.endswith("_mde")]
        dynamics = [k for k in known if k not in mdes]
        listed = "; ".join(f"{what} {', '.join(names)}" for what, names in
                           (("dynamics models", dynamics), ("MDEs", mdes)) if names)
        raise FileNotFoundError(
            f"no checkpoint file '{path_or_name}' and no shipped model of that name in "
            f"{pretrained_dir()} (known: {listed or 'none'})")
    raise FileNotFoundError(f"checkpoint not found: {path_or_name}")


def default_pretrained(domain_name: str) -> str:
    """The name of the shipped source model of a domain (``rope`` -> ``source_rope``; the
    domain table's ``pretrained``). Unknown domain: ``UnknownDomainError`` (a KeyError)."""
    from focus_drake.domains.table import domain_entry

    return domain_entry(domain_name).pretrained


def package_map_add(package_map) -> None:
    """Register the ``focus_drake`` package (models/package.xml) with a Drake PackageMap."""
    if not package_map.Contains("focus_drake"):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))


def make_parser(plant):
    """A Drake Parser for ``plant`` with the ``focus_drake`` package registered.

    Drake's default package map declares the remote ``drake_models`` package; with
    ``DRAKE_ALLOW_NETWORK=meshcat`` (no package downloads, as in our tests) constructing a
    Parser then fails even though nothing would be downloaded. We allow ``package_map`` only
    while the Parser is constructed and restore the setting before any model is resolved, so
    a download is still refused should anything ever ask for one.
    """
    import os

    from pydrake.multibody.parsing import Parser

    key = "DRAKE_ALLOW_NETWORK"
    saved = os.environ.get(key)
    if saved is not None and "package_map" not in saved.split(":") and saved != "":
        os.environ[key] = saved + ":package_map"
    try:
        parser = Parser(plant)
    finally:
        if saved is not None:
            os.environ[key] = saved
    package_map_add(parser.package_map())
    return parser
