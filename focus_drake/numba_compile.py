"""One way to compile the project's numba kernels: ``numba.njit(cache=True)`` where a cache
location is writable, else in memory with one warning per module.

numba refuses ``cache=True`` at decoration time when it finds no writable cache location (a
read-only install with no writable user cache), which would make the kernel modules fail to
import. ``compiled(module_name, **options)`` returns a decorator that falls back to compiling
without the on-disk cache then (the same machine code; only the first call of every process
compiles again).

:func:`warm_kernels` compiles every kernel module's kernels (or loads them from the cache) by
one tiny call of each through the code that calls it in a run, so that the signatures compiled
are the ones a run uses. A process that spawns workers calls it first when
:func:`kernels_cached` says the cache lacks some kernel (a fresh clone, an edited kernel):
:class:`focus_drake.runs.online.workers.EpisodePool` (its workers wait for it after building
their scenes) and the local sweep. The workers then load numba's cache instead of each
compiling the kernels again (4-15 s each). With the cache in place nothing is warmed (loading
it in the parent would only compete with the workers for the CPU).
"""

from __future__ import annotations

import importlib
import time
import warnings

import numpy as np  # numba itself is imported by the kernel modules only (see compiled)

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
    "focus_drake.learning.mde_kernels": "focus_drake.learning.mde",
    "focus_drake.rope.ik_kernel": "focus_drake.rope.kinematics",
}


def warm_kernels(modules=tuple(KERNEL_MODULES)) -> float:
    """Compile, or load from numba's on-disk cache, the kernels of ``modules`` (names of kernel
    modules, default all: one tiny call of each kernel through the code a run calls it with).
    Returns the seconds it took (a few seconds per module without a cache, well under one with
    it)."""
    start = time.perf_counter()
    for name in modules:
        importlib.import_module(KERNEL_MODULES[name]).warm_compiled()
    return time.perf_counter() - start


def kernels_cached(modules=tuple(KERNEL_MODULES)) -> bool:
    """Whether numba's on-disk cache holds code of every kernel of ``modules`` (names of kernel
    modules) compiled from its current source, so that a new process would load rather than
    compile it. Reads numba's cache index (numba internals: any failure counts as not cached,
    and then warming is the safe choice). Kernels inlined into others (``inline="always"``)
    have no cache of their own and are not counted."""
    try:
        import numba

        for name in modules:
            for obj in vars(importlib.import_module(name)).values():
                if (isinstance(obj, numba.core.registry.CPUDispatcher)
                        and obj.py_func.__module__ == name
                        and obj.targetoptions.get("inline", "never") != "always"
                        and not obj._cache._cache_file._load_index()):
                    return False
    except Exception:  # noqa: BLE001 - numba internals: report "not cached"
        return False
    return True
