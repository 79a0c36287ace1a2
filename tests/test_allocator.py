"""psvh.allocator: glibc keeps freed buffers mapped, so a repeated step faults no pages in again."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from psvh.allocator import keep_freed_memory

# a "step": buffers of 1-20 MiB allocated, written and freed, 30 times; prints the minor page faults it took
STEP_LOOP = """
import resource, sys
if sys.argv[1] == "keep":
    from psvh.allocator import keep_freed_memory
    assert keep_freed_memory()
import numpy as np
def step():
    buffers = [np.ones(size * 2**20 // 8) for size in (1, 3, 6, 12, 20)]
    del buffers
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(30):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str, **env) -> int:
    out = subprocess.run([sys.executable, "-c", STEP_LOOP, mode], capture_output=True, text=True, check=True,
                         env={**os.environ, **env})
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_a_repeated_step_faults_its_buffers_in_once_instead_of_every_time():
    default, kept = _faults("default"), _faults("keep")
    # 30 steps × 42 MiB of fresh pages with glibc's defaults (≈ 10^4 faults per step): the heap top is trimmed
    # after each step and faulted in again at the next; kept, the same pages are reused
    assert default > 30 * 1000
    assert kept < default / 20


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_a_user_malloc_setting_wins(monkeypatch):
    monkeypatch.setenv("MALLOC_ARENA_MAX", "2")
    assert keep_freed_memory() is False
    monkeypatch.delenv("MALLOC_ARENA_MAX")
    monkeypatch.setenv("PSVH_MALLOC", "glibc")
    assert keep_freed_memory() is False
