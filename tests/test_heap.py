"""acvstereo.heap: freed memory reused instead of faulted in afresh."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# A child process (the setting is process-wide): page faults of filling fresh 64 MB tensors, each
# freed before the next, after three such (the first frees can leave blocks a little too small for
# an aligned request, until they merge): the fewest of four, with and without retain_freed_memory().
_CHILD = """
import json, resource, sys
from acvstereo.heap import retain_freed_memory
import torch
applied = retain_freed_memory() if sys.argv[1] == "retain" else False
def faults_of_a_fresh_tensor():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    torch.empty(16 * 2**20).fill_(1.0)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
for _ in range(3):
    faults_of_a_fresh_tensor()
print(json.dumps({"applied": applied, "faults": min(faults_of_a_fresh_tensor() for _ in range(4))}))
"""


def _fills(mode: str) -> dict:
    env = {**os.environ, "THP_MEM_ALLOC_ENABLE": "0"}  # 4 KiB pages: one fault per page
    done = subprocess.run([sys.executable, "-c", _CHILD, mode], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_retained_memory_is_reused_without_page_faults():
    kept, default = _fills("retain"), _fills("default")
    if not kept["applied"]:
        pytest.skip("this C library has no mallopt (not glibc)")
    pages = 64 * 2**20 // 4096
    assert default["faults"] > pages // 2  # glibc unmapped the freed 64 MB and maps it in again
    assert kept["faults"] < pages // 20

