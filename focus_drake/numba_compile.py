"""One way to compile the project's numba kernels: ``numba.njit(cache=True)`` where a cache
location is writable, else in memory with one warning per module.

numba refuses ``cache=True`` at decoration time when it finds no writable cache location (a
read-only install with no writable user cache), which would make the kernel modules fail to
import. ``compiled(module_name, **options)`` returns a decorator that falls back to compiling
without the on-disk cache then (the same machine code; only the first call of every process
compiles again).

:func:`warm_kernels` compiles every kernel module's kernels (or loads them from the cache) by
one tiny call of each through the code that calls it in a run, so that the signatures compiled
are the ones a run uses, and then writes a small stamp file next to numba's cache of the module
(``<module>.focus-drake-warm.json``: the kernel and caller sources' modification times and
sizes, numba and Python versions, the CPU). A process that spawns workers calls it first when
:func:`kernels_cached` finds some module's stamp missing or stale (a fresh clone, an edited
kernel, another numba or CPU):
:class:`focus_drake.runs.online.workers.EpisodePool` (its workers wait for it after building
their scenes) and the local sweep. The workers then load numba's cache instead of each
compiling the kernels again (4-15 s each). With the stamps current nothing is warmed (loading
the cache in the parent would only compete with the workers for the CPU), nor without a disk
cache (the workers could not load what the parent compiled).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np  # numba itself is imported by the kernel modules only (see compiled)

from focus_drake.checks.fields import load_json

_WARNED: set[str] = set()


def compiled(module_name: str, **options):
    """Decorator: ``numba.njit(cache=True, **options)``, or ``numba.njit(**options)`` when numba
    cannot cache (warned once per ``module_name``)."""
    import numba

    def decorate(function):
        try:
            return numba.njit(cache=True, **options)(function)
        except RuntimeError as error:
            if module_name not in _WARNED:
                _WARNED.add(module_name)
                warnings.warn(f"{module_name}: {error}; compiling without a cache",
                              RuntimeWarning, stacklevel=2)
            return numba.njit(**options)(function)

    return decorate


def kernel_array(x, dtype=np.float64) -> np.ndarray:
    """``x`` as a C-ordered, aligned, writeable array of ``dtype`` (None: its own) for a
    kernel's argument; a copy only when it is not one already. numba compiles (and caches) a
    separate version of a kernel for read-only arrays (a broadcast IK seed, a slice of a
    read-only array), which a process would then compile again instead of loading the one
    :func:`warm_kernels` compiled."""
    return np.require(x, dtype=dtype, requirements=("C", "A", "W"))


# Every module that compiles kernels with ``compiled``, and the module whose
# ``warm_compiled()`` compiles them through the code that calls them (a test checks that the
# table is complete). Names, not imports: the kernels' callers import this module.
KERNEL_MODULES = {
    "focus_drake.voxel_kernels": "focus_drake.voxel_kernels",
    "focus_drake.learning.mde_kernels": "focus_drake.learning.mde.estimator",
    "focus_drake.rope.ik_kernel": "focus_drake.rope.kinematics",
}


def warm_kernels(modules=tuple(KERNEL_MODULES)) -> float:
    """Compile, or load from numba's on-disk cache, the kernels of ``modules`` (names of kernel
    modules, default all: one tiny call of each kernel through the code a run calls it with),
    then write each module's warm stamp next to numba's cache of it (see
    :func:`kernels_cached`; none for a module without a disk cache). Returns the seconds it
    took (a few seconds per module without a cache, well under one with it)."""
    start = time.perf_counter()
    for name in modules:
        importlib.import_module(KERNEL_MODULES[name]).warm_compiled()
        try:
            path = _stamp_path(name)
            if path is not None:
                from focus_drake.data import atomic_write_json, outside_stage

                with outside_stage():  # a cache's stamp, not an output of a step
                    atomic_write_json(path, _stamp(name))
        except Exception as error:  # noqa: BLE001 - numba internals or an unwritable cache:
            # the kernels are warm; without the stamp the next parent only warms them again
            warnings.warn(f"{name}: could not record the warm-up in numba's cache ({error})",
                          RuntimeWarning, stacklevel=2)
    return time.perf_counter() - start


def kernels_cached(modules=tuple(KERNEL_MODULES)) -> bool:
    """Whether a new process would load rather than compile the kernels of ``modules`` (names
    of kernel modules) that a run calls: each module's warm stamp, written by
    :func:`warm_kernels` after it compiled exactly those signatures into numba's cache, matches
    the module's and its caller's current source (modification time and size, as numba's own
    source stamp), the numba and Python versions and the CPU (numba's index is keyed by
    signature and CPU, so an entry of another signature, say one float32 call, or of another
    machine does not count), and numba's index files are still there. A module whose kernels
    have no disk cache (numba found no writable cache location) counts as cached: a worker
    could not load what a parent compiled anyway. Any failure reading numba's internals counts
    as not cached (then warming is the safe choice)."""
    try:
        for name in modules:
            path = _stamp_path(name)
            if path is None:
                continue
            try:
                recorded = load_json(path.read_text())
            except (OSError, ValueError):
                return False
            if recorded != _stamp(name) or not all(
                    os.path.exists(k._cache._cache_file._index_path) for k in _kernels(name)):
                return False
    except Exception:  # noqa: BLE001 - numba internals: report "not cached"
        return False
    return True


def _kernels(name: str) -> list:
    """The dispatchers module ``name`` compiles with :func:`compiled` (kernels inlined into
    others, ``inline="always"``, have no cache of their own and are left out)."""
    import numba

    return [obj for obj in vars(importlib.import_module(name)).values()
            if isinstance(obj, numba.core.registry.CPUDispatcher)
            and obj.py_func.__module__ == name
            and obj.targetoptions.get("inline", "never") != "always"]


def _stamp_path(name: str) -> Path | None:
    """Where module ``name``'s warm stamp lives (numba's cache folder of its kernels), or None
    when its kernels have no disk cache."""
    paths = {k._cache.cache_path for k in _kernels(name)}
    if None in paths or not paths:
        return None
    (folder,) = paths  # numba keeps one module's caches in one folder
    return Path(folder) / f"{name.rsplit('.', 1)[-1]}.focus-drake-warm.json"


def _stamp(name: str) -> dict:
    """What a warm-up of module ``name`` depends on: the source of the kernels and of the code
    that calls them (their signatures), numba and Python, the CPU numba compiles for."""
    import numba
    from numba.core.registry import cpu_target

    def source(module_name: str) -> list:
        st = os.stat(importlib.util.find_spec(module_name).origin)  # without importing it
        return [st.st_mtime, st.st_size]

    return {"kernels": source(name), "caller": source(KERNEL_MODULES[name]),
            "numba": numba.__version__, "python": list(sys.version_info[:2]),
            "cpu": [str(x) for x in cpu_target.target_context.codegen().magic_tuple()]}
