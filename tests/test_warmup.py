"""The install-time warm-up compiles exactly the kernels the demo's commands dispatch from Python.

``bins500_graph.cli.warmup.KERNELS`` names each kernel with one signature.  Checked against the kernels a
real run dispatches: the demo's commands (``calibrate``, ``evaluate`` with the smoother, as
``bins500 demo`` calls them on an MCAP recording) on a short simulated drive, in a fresh interpreter;
every dispatcher of the package that holds a signature afterwards and did not get it while another kernel
was being compiled (numba's compile events: a callee is compiled or loaded from the cache then) is a
Python-level dispatch.  A missing entry would be compiled in
the user's first command, an entry never dispatched is compilation nobody needs.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bins500_graph.cli import warmup

pytestmark = pytest.mark.xdist_group("warmup")

_PROBE = r"""
import json, sys, tempfile
from pathlib import Path
from numba.core import event
from numba.core.registry import CPUDispatcher
from bins500_graph.cli import warmup

nested, depth, before = set(), [0], [set()]


def held():  # (module, function, signature) of every package dispatcher's overloads
    out = set()
    for name, mod in list(sys.modules.items()):
        if name.startswith("bins500_graph"):
            for obj in vars(mod).values():
                if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name:
                    out.update((name, obj.py_func.__name__, str(tuple(sig))) for sig in obj.signatures)
    return out


class Listener(event.Listener):
    # what a compilation adds besides its own signature (callees compiled or loaded from the cache) is nested
    def on_start(self, ev):
        if depth[0] == 0:
            before[0] = held()
        depth[0] += 1

    def on_end(self, ev):
        depth[0] -= 1
        if depth[0] == 0:
            d = ev.data["dispatcher"]
            own = (d.py_func.__module__, d.py_func.__name__, str(tuple(ev.data["args"])))
            nested.update(held() - before[0] - {own})

event.register("numba:compile", Listener())
with tempfile.TemporaryDirectory() as tmp:
    warmup.run_short_drive(Path(tmp), duration_s=float(sys.argv[1]), imu_rate_hz=float(sys.argv[2]))
used = held() - nested
print("USED " + json.dumps(sorted(used)))
print("NESTED " + json.dumps(sorted(nested)))
"""


def test_warmup_table_is_what_the_demo_commands_dispatch(tmp_path):
    # 300 s (120 s standstill for the alignment) at 200 Hz: the argument types do not depend on the rate
    proc = subprocess.run([sys.executable, "-c", _PROBE, "300", "200"], capture_output=True, text=True,
                          timeout=1800, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("USED "))
    used = {tuple(x) for x in json.loads(line[5:])}
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("NESTED "))
    nested = {tuple(x) for x in json.loads(line[7:])}
    table = {(f"bins500_graph.{module}", name, str(tuple(sig)))
             for model, module, name, sig, _ in warmup.KERNELS if model == "phi"}
    missing = used - table
    assert not missing, f"dispatched by the demo's commands but not in warmup.KERNELS: {sorted(missing)}"
    # a kernel this process compiled inside another one first (cold cache) and then also called from
    # Python carries the signature without a trace of the Python call: not counted as unused
    unused = table - used - nested
    assert not unused, f"in warmup.KERNELS (phi) but not dispatched by the demo's commands: {sorted(unused)}"


def test_table_entries_resolve_to_dispatchers():
    for i, (model, module, name, sig, cost) in enumerate(warmup.KERNELS):
        disp = warmup.dispatcher(i)
        assert disp.py_func.__name__ == name, (module, name)
        assert model in ("phi", "bins500-17") and cost > 0.0
        assert all(t.__class__.__module__.startswith("numba") for t in sig), (module, name)
