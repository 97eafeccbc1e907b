"""One way to compile the project's numba kernels: ``numba.njit(cache=True)`` where a cache
location is writable, else in memory with one warning per module.

numba refuses ``cache=True`` at decoration time when it finds no writable cache location (a
read-only install with no writable user cache), which would make the kernel modules fail to
import. ``compiled(module_name, **options)`` returns a decorator that falls back to compiling
without the on-disk cache then (the same machine code; only the first call of every process
compiles again).
"""

from __future__ import annotations

import warnings

import numba

_WARNED: set[str] = set()


def compiled(module_name: str, **options):
    """Decorator: ``numba.njit(cache=True, **options)``, or ``numba.njit(**options)`` when numba
    cannot cache (warned once per ``module_name``)."""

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
