"""The offline tools' allocator setting (tools/memory.py): freed batches are reused."""

import subprocess
import sys
import textwrap

import pytest

# allocate and free a batch's worth of arrays (six of 5 MB, as a 65536-sample batch with every
# budget term on) ten times; count the minor page faults
PROBE = textwrap.dedent("""
    import resource, sys
    import numpy as np
    from ck_attitude_monitor.tools.memory import keep_freed_memory
    ok = keep_freed_memory() if sys.argv[1] == 'tuned' else None
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    np.ones(1 << 20).sum()                          # numpy itself warmed up
    before = faults()
    for _ in range(10):
        batch = [np.ones(655360) for _ in range(6)]   # 5.2 MB each, written (touched)
        del batch
    print(ok, faults() - before)
""")


def probe(mode: str) -> tuple:
    out = subprocess.run([sys.executable, '-c', PROBE, mode], capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], int(out[1])


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc only')
def test_keep_freed_memory_stops_the_page_faults_of_repeated_batches():
    ok, tuned = probe('tuned')
    _, default = probe('default')
    assert ok == 'True'
    pages = 6 * 655360 * 8 // 4096                  # 4 kB pages of one batch
    assert tuned <= 1.2 * pages                      # the first batch only
    assert default > 3 * tuned                       # faulted in again, batch after batch


def test_keep_freed_memory_is_called_by_the_cli_and_idempotent():
    from ck_attitude_monitor.tools import memory
    first = memory.keep_freed_memory()
    assert memory.keep_freed_memory() is first
    assert len(memory._done) == 1
