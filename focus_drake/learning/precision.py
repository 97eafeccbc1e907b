"""Inference precision: fp32 (always) or bf16 where the CPU multiplies bf16 natively (pure torch).

The planner's dynamics and MDE calls can run their networks in bfloat16
(``DynamicsModel.inference_precision``, ``ModelDeviationEstimator.inference_precision``):
normalisation, frames and outputs stay float32, only the layers' weights and activations are
bf16. A bf16 copy of the layers is made on first use and rebuilt when the weights change.

bf16 pays only where the CPU has bf16 dot products (x86 ``avx512_bf16`` or ``amx_bf16``): on a
CPU without them torch converts every operand and bf16 runs several times *slower* than fp32
(measured on an AVX2-only EPYC: 0.15x at batch 1,024, docs/results/bf16/). So a run asks for a
precision and :func:`resolve_precision` gives the one used: ``"bf16"`` only on such a CPU,
otherwise ``"fp32"``, with the detection recorded (:func:`precision_record`).
docs/learning.md has the accuracy measurements behind the default (fp32).
"""

from __future__ import annotations

import copy
import functools
import warnings

import torch
from torch import nn

PRECISIONS = ("fp32", "bf16")
NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


@functools.lru_cache(maxsize=1)
def cpu_bf16_flags() -> tuple[str, ...]:
    """The CPU's native bf16 instruction flags (from /proc/cpuinfo; empty elsewhere or when it
    cannot be read)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return tuple(flag for flag in NATIVE_BF16_FLAGS if flag in flags)
    except OSError:
        pass
    return ()


def native_bf16() -> bool:
    """Whether this CPU has native bf16 dot products (``avx512_bf16`` or ``amx_bf16``)."""
    return bool(cpu_bf16_flags())


def check_precision(who: str, precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"{who}: unknown precision '{precision}'; known: {', '.join(PRECISIONS)}")
    return precision


def resolve_precision(requested: str, native: bool | None = None) -> str:
    """The precision used for ``requested``: ``"bf16"`` only where the CPU has native bf16
    (``native``: the detection, default :func:`native_bf16`), otherwise ``"fp32"`` with a
    warning (emulated bf16 is slower than fp32 and no more accurate)."""
    check_precision("inference precision", requested)
    native = native_bf16() if native is None else native
    if requested == "bf16" and not native:
        warnings.warn("inference precision bf16 asked for, but this CPU has no native bf16 "
                      f"({' / '.join(NATIVE_BF16_FLAGS)}): using fp32", RuntimeWarning,
                      stacklevel=2)
        return "fp32"
    return requested


def precision_record(requested: str) -> dict:
    """What a run records about its inference precision (config.json ``"inference"``)."""
    return {"requested": requested, "used": resolve_precision(requested),
            "cpu_native_bf16": native_bf16(), "cpu_bf16_flags": list(cpu_bf16_flags())}


def _weights_key(modules) -> tuple:
    # torch bumps a tensor's _version on every in-place write (optimisers, load_state_dict).
    return tuple((id(p), p._version) for m in modules if m is not None for p in m.parameters())


class ReducedCopies:
    """bf16 copies of some layers, rebuilt when their fp32 weights change."""

    def __init__(self):
        self._key, self._copies = None, None

    def get(self, *modules: nn.Module | None) -> tuple:
        key = _weights_key(modules)
        if self._copies is None or key != self._key:
            with torch.no_grad():
                self._copies = tuple(None if m is None else copy.deepcopy(m).to(torch.bfloat16)
                                     for m in modules)
            self._key = key
        return self._copies
