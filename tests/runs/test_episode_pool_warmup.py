"""EpisodePool warms numba's cache before its workers' first episode when the cache lacks a
kernel (focus_drake.numba_compile.kernels_cached), and cleans up if that fails."""

import pytest

import focus_drake.numba_compile as numba_compile
from focus_drake.runs.online.workers import EpisodePool


def test_episode_pool_warms_an_uncached_cache_first_and_cleans_up_if_that_fails(monkeypatch):
    calls = []
    monkeypatch.setattr(numba_compile, "kernels_cached", lambda: False)

    def failing_warm():
        calls.append("warm")
        raise RuntimeError("no compiler")

    monkeypatch.setattr(numba_compile, "warm_kernels", failing_warm)
    closed = []
    monkeypatch.setattr(EpisodePool, "close", lambda self: closed.append(self._pool) or
                        (self._pool.terminate(), self._pool.join()))
    with pytest.raises(RuntimeError, match="no compiler"):
        EpisodePool(1, "target_rope")
    assert calls == ["warm"] and len(closed) == 1
