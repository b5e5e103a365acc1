"""keep_freed_memory: large freed blocks are reused instead of being page-faulted anew."""

import subprocess
import sys

import pytest

PROBE = """
import resource, sys, torch
from sb3_tdmpc_pc2.allocator import keep_freed_memory
kept = keep_freed_memory()
def step():  # an update's pattern: several large temporaries alive at once, then all freed
    live = [torch.empty(2 * 2**20).fill_(1.0) for _ in range(8)]  # 8 MB each, every page touched
    del live
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print(kept, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


def faults_per_allocation(env: dict[str, str]) -> tuple[str, float]:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, env=env).stdout
    kept, faults = out.split()
    return kept, float(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_blocks_are_reused_unless_turned_off():
    import os

    # glibc raises its mmap threshold by itself as blocks are freed, by an amount that depends on the
    # process's history; pinning the start value (128 KiB, glibc's default) makes the baseline
    # deterministic: every 8 MB block is a fresh mmap. keep_freed_memory's mallopt overrides it.
    env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "131072"}
    kept, faults = faults_per_allocation({**env, "SB3_TDMPC_KEEP_FREED_MEMORY": "1"})
    off, faults_off = faults_per_allocation({**env, "SB3_TDMPC_KEEP_FREED_MEMORY": "0"})
    assert (kept, off) == ("True", "False")
    assert faults_off > 4096  # 64 MB of temporaries: at least a quarter of their pages fresh each time
    assert faults < 0.05 * faults_off
