"""Importing the package turns off numpy's transparent-huge-page advice (bins500_graph/__init__.py); the command
line keeps freed column-length blocks for reuse (bins500_graph/cli/app.py).

Checked on the kernel's own account of the process (``AnonHugePages`` in /proc/self/smaps_rollup) after a
64 MB array is touched, in a fresh interpreter, with numpy's behaviour kept as the control: where the
control gets no huge pages either (THP off, or not Linux) the test has nothing to compare and is skipped.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

_PROBE = """
import bins500_graph, numpy as np
a = np.ones((64 << 20) // 8)
kb = 0
for line in open('/proc/self/smaps_rollup'):
    if line.startswith('AnonHugePages:'):
        kb = int(line.split()[1])
print(kb)
"""


def _huge_kb(keep_numpy: bool) -> int:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMPY_MADVISE_HUGEPAGE", "BINS500_NUMPY_HUGEPAGE")}
    if keep_numpy:
        env["BINS500_NUMPY_HUGEPAGE"] = "1"
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


def _thp_mode() -> str:
    """The kernel's transparent-huge-page mode (``always``, ``madvise``, ``never``; empty where unknown)."""
    try:
        text = Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return ""
    return text.split("[", 1)[1].split("]", 1)[0] if "[" in text else ""


@pytest.mark.skipif(not Path("/proc/self/smaps_rollup").exists(), reason="needs Linux /proc")
def test_large_arrays_get_no_huge_pages():
    if _thp_mode() != "madvise":
        pytest.skip(f"THP mode {_thp_mode() or 'unknown'!r}: only under 'madvise' does numpy's advice decide")
    control = _huge_kb(keep_numpy=True)
    if control == 0:
        pytest.skip("the kernel gives no transparent huge pages here even with numpy's advice")
    assert control >= 2048  # numpy's advice honoured: at least one 2 MB page
    assert _huge_kb(keep_numpy=False) == 0


# ---- the command line's allocator settings (bins500_graph/cli/app.py, _keep_large_blocks)

_REUSE_PROBE = """
import resource, sys
import numpy as np
from bins500_graph.cli.app import _keep_large_blocks
_keep_large_blocks()
a = np.ones(3_000_000); del a       # a column-length block (24 MB), freed
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(3_000_000); del a       # the next one
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux") or os.confstr("CS_GNU_LIBC_VERSION") is None,
                    reason="glibc's mallopt only")
def test_command_line_reuses_a_freed_column_block():
    """After ``_keep_large_blocks`` a freed 24 MB block is reused: the next array of that size faults (almost)
    none of its 5,860 pages in (glibc's defaults map it afresh or grow the heap into new pages: a few hundred
    to thousands of faults measured)."""
    env = {k: v for k, v in os.environ.items() if k != "BINS500_MALLOC_DEFAULTS"}
    out = subprocess.run([sys.executable, "-c", _REUSE_PROBE], env=env, capture_output=True, text=True, check=True)
    assert int(out.stdout.strip()) < 50  # 0 measured
