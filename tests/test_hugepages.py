"""Importing the package turns off numpy's transparent-huge-page advice (bins500_graph/__init__.py).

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
