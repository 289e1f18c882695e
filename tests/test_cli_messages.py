"""Progress and messages of the command line: bars only on a terminal, ``--quiet``, ``--version``, help on every
argument and option, and one line naming the extra when an optional package is missing (exit code 2)."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
from importlib.metadata import version

import pytest
import typer.main

from bins500_graph.base import progress
from bins500_graph.cli.app import OPTIONAL_EXTRAS, app

CLI = [sys.executable, "-m", "bins500_graph.cli.app"]


def _on_terminal(args: list[str], timeout_s: float = 300.0) -> tuple[int, str]:
    """Run the CLI with stderr (and stdout) on a pseudo-terminal; returns (exit code, everything written)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(args, stdout=slave, stderr=slave, stdin=subprocess.DEVNULL,
                            env={**os.environ, "COLUMNS": "120", "TERM": "xterm"})
    os.close(slave)
    chunks = []
    while True:
        ready, _, _ = select.select([master], [], [], timeout_s)
        if not ready:
            proc.kill()
            raise AssertionError("the command did not finish")
        try:
            data = os.read(master, 65536)
        except OSError:  # the slave side closed: the process ended
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(), b"".join(chunks).decode(errors="replace")


@pytest.fixture(scope="module")
def recording(drive_file):
    return drive_file("figure8", duration_s=120.0, align_s=30.0, imu_rate_hz=100.0, seed=11)


def test_progress_bars_on_a_terminal_only(recording, tmp_path):
    args = ["evaluate", str(recording), "--outage", "20", "--period", "60", "--no-smoother"]
    code, text = _on_terminal(CLI + args + ["--out", str(tmp_path / "tty")])
    assert code == 0, text
    assert "outage protocol" in text and "\x1b[" in text  # a rich bar, with its ANSI codes
    assert "forward filter" in text  # the protocol's aided forward run shows its bar (patterns go on from its snapshots)
    piped = subprocess.run(CLI + args + ["--out", str(tmp_path / "pipe")], capture_output=True, text=True)
    assert piped.returncode == 0, piped.stderr
    assert "\x1b[" not in piped.stdout + piped.stderr and "outage protocol (RMS" in piped.stdout
    assert "outage protocol  " not in piped.stderr  # no bar text either
    code, quiet = _on_terminal(CLI + ["--quiet"] + args + ["--out", str(tmp_path / "quiet")])
    assert code == 0 and "━" not in quiet and "outage protocol (RMS" in quiet


def test_library_is_silent_without_a_renderer():
    assert not progress.active()
    seen = []

    class Recorder:
        def start(self, name, total):
            seen.append(("start", name, total))
            return name

        def update(self, handle, advance, fields):
            seen.append(("update", handle, advance, dict(fields)))

        def stop(self, handle):
            seen.append(("stop", handle))

    with progress.task("quiet", total=2) as bar:
        bar.advance()
    assert seen == []
    previous = progress.set_renderer(Recorder())
    try:
        with progress.task("shown", total=2) as bar:
            bar.advance(1, error="0.5")
    finally:
        progress.set_renderer(previous)
    assert seen == [("start", "shown", 2), ("update", "shown", 1, {"error": "0.5"}), ("stop", "shown")]


class _Recorder:
    """A progress renderer that keeps every call."""

    def __init__(self):
        self.calls = []

    def start(self, name, total):
        self.calls.append(("start", name, total))
        return name

    def update(self, handle, advance, fields):
        self.calls.append(("update", handle, advance, dict(fields)))

    def stop(self, handle):
        self.calls.append(("stop", handle))

    def updates(self, name):
        return [c for c in self.calls if c[0] == "update" and c[1] == name]


def test_forward_filter_and_smoother_iterations_report_progress(drive_factory):
    """The forward filter advances in recording seconds, per GNSS epoch and at most ~200 times (never per
    IMU sample); the smoother advances once per Levenberg-Marquardt iteration with the graph error."""
    from bins500_graph.calibration.file import calibration_for
    from bins500_graph.config import load_config
    from bins500_graph.filter.forward import run_forward
    from bins500_graph.prefilter.stage import clean_imu
    from bins500_graph.smoother import smooth
    from bins500_graph.smoother.initial import forward_initial

    rec = drive_factory("figure8", duration_s=120.0, align_s=30.0, imu_rate_hz=100.0, seed=11)
    cfg = load_config(overrides={"smoother": {"covariance": False}})
    imu = clean_imu(rec, calibration_for(rec, None), cfg)
    shown = _Recorder()
    previous = progress.set_renderer(shown)
    try:
        fwd = run_forward(rec, cfg, imu=imu)
        sm = smooth(rec, imu, forward_initial(fwd), cfg)
    finally:
        progress.set_renderer(previous)
    span = float(rec.imu.index[-1] - rec.imu.index[0])
    start = [c for c in shown.calls if c[0] == "start" and c[1] == "forward filter [s]"]
    assert len(start) == 1 and start[0][2] == pytest.approx(span, abs=0.02)
    forward = shown.updates("forward filter [s]")
    assert 20 <= len(forward) <= 202 and sum(c[2] for c in forward) == pytest.approx(start[0][2], rel=1e-9)
    assert ("stop", "forward filter [s]") in shown.calls
    iterations = shown.updates("smoother iterations")
    log = sm.solver_log
    assert len(iterations) == int(log["iteration"].max()) >= 1  # one per iteration, accepted or not
    final = float(log.loc[log["accepted"], "error"].iloc[-1])
    assert iterations[-1][3]["error"].startswith(f"{final:.6g} (initial {float(log['error'].iloc[0]):.6g})")
    assert ("stop", "smoother iterations") in shown.calls


def test_version():
    done = subprocess.run(CLI + ["--version"], capture_output=True, text=True)
    assert done.returncode == 0
    assert done.stdout.strip() == f"bins500-graph {version('bins500-graph')}"


def test_every_argument_and_option_has_help():
    missing = []

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, path + [name])
        else:
            missing.extend(f"{' '.join(path)} {p.name}" for p in cmd.params if not getattr(p, "help", None))

    walk(typer.main.get_command(app), ["bins500"])
    assert missing == []


_BLOCK = """
import builtins, runpy, sys
real = builtins.__import__
def blocked(name, *a, **k):
    if name.split('.')[0] == {module!r}:
        raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
    return real(name, *a, **k)
builtins.__import__ = blocked
sys.argv = ['bins500'] + {args!r}
runpy.run_module('bins500_graph.cli.app', run_name='__main__')
"""


@pytest.fixture(scope="module")
def run_dir(recording, tmp_path_factory):
    run = tmp_path_factory.mktemp("messages") / "run"
    subprocess.run(CLI + ["forward", str(recording), "--out", str(run)], check=True, capture_output=True)
    return run


@pytest.mark.parametrize("module, extra, command", [
    ("matplotlib", "report", ["report", "{run}"]),
    ("allantools", "identify", ["identify", "{static}", "--out", "{tmp}/identify"]),
    ("simplekml", "export", ["export", "{run}", "--format", "kml", "-o", "{tmp}/t.kml"]),
])
def test_missing_extra_is_one_line_exit_2(module, extra, command, run_dir, drive_file, tmp_path):
    run = run_dir
    static = drive_file("static", duration_s=120.0, align_s=120.0, imu_rate_hz=100.0, seed=2)
    args = [a.format(run=run, static=static, tmp=tmp_path) for a in command]
    done = subprocess.run([sys.executable, "-c", _BLOCK.format(module=module, args=args)], capture_output=True,
                          text=True)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"pip install 'bins500-graph[{extra}]'" in lines[0] and "error" in lines[0]
    assert "Traceback" not in done.stderr


def test_extras_named_exist_in_the_package_metadata():
    from importlib.metadata import metadata

    extras = set(metadata("bins500-graph").get_all("Provides-Extra") or [])
    assert set(OPTIONAL_EXTRAS.values()) <= extras
