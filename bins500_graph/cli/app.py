"""Command-line interface: a thin layer; each command calls ``bins500_graph.cli.commands.<name>.run``.

Heavy modules (numba kernels, mcap, gtsam, matplotlib) are imported inside the commands, so
``bins500 --help`` answers quickly.
"""

from __future__ import annotations

import ctypes
import importlib
import logging
import os
import sys
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="bins500-graph: replay workbench for BINS-500-class inertial-satellite navigation.")
import_app = typer.Typer(no_args_is_help=True, help="Import a recording from another format into MCAP.")
app.add_typer(import_app, name="import")


#: optional packages -> the extra that installs them (a missing one: one line naming it, exit code 2)
OPTIONAL_EXTRAS = {"matplotlib": "report", "allantools": "identify", "mcap_ros2": "ros", "rosbags": "ros",
                   "pyulog": "ulog", "simplekml": "export", "gpxpy": "export", "distributed": "distributed",
                   "onavdata": "onav"}
_PACKAGE_NAMES = {"mcap_ros2": "mcap-ros2-support"}
_STATE = {"quiet": False}


def _progress_renderer():
    """The rich renderer when stderr is a terminal and --quiet is not given, else None (silent)."""
    if _STATE["quiet"] or not sys.stderr.isatty():
        return None
    from bins500_graph.cli.progress_view import RichRenderer

    return RichRenderer()


def _run(command: str, **kwargs) -> None:
    """Call ``commands.<command>.run(**kwargs)`` and map errors to a one-line message and exit code."""
    from bins500_graph.base import progress
    from bins500_graph.base.errors import Bins500Error

    previous = progress.set_renderer(_progress_renderer())
    try:
        module = importlib.import_module(f"bins500_graph.cli.commands.{command}")
        module.run(**kwargs)
    except ModuleNotFoundError as exc:
        root = (exc.name or "").split(".")[0]
        if root not in OPTIONAL_EXTRAS:
            if os.environ.get("BINS500_DEBUG"):
                raise
            typer.echo(f"bins500 {command}: internal error: ModuleNotFoundError: {exc} (set BINS500_DEBUG=1 for a "
                       "traceback)", err=True)
            raise typer.Exit(1)
        typer.echo(f"bins500 {command}: error: needs the Python package {_PACKAGE_NAMES.get(root, root)}: "
                   f"pip install 'bins500-graph[{OPTIONAL_EXTRAS[root]}]'", err=True)
        raise typer.Exit(2)
    except Bins500Error as exc:
        typer.echo(f"bins500 {command}: error: {exc}", err=True)
        raise typer.Exit(exc.exit_code)
    except KeyboardInterrupt:
        typer.echo(f"bins500 {command}: interrupted", err=True)
        raise typer.Exit(130)
    except (typer.Exit, SystemExit):
        raise
    except Exception as exc:  # noqa: BLE001 - the CLI never shows a traceback unless asked
        if os.environ.get("BINS500_DEBUG"):
            raise
        msg = " ".join(f"{type(exc).__name__}: {exc}".split())
        typer.echo(f"bins500 {command}: internal error: {msg} (set BINS500_DEBUG=1 for a traceback)", err=True)
        raise typer.Exit(1)
    finally:
        progress.set_renderer(previous)


def _reference_options(reference, reference_format, reference_lever, reference_time_offset, reference_topic,
                       reference_origin):
    from bins500_graph.cli.reference_options import ReferenceOptions

    return ReferenceOptions(path=reference, fmt=reference_format, lever=reference_lever,
                            time_offset_s=reference_time_offset, topic=reference_topic, origin=reference_origin)


REFERENCE_HELP = {
    "reference": "Reference trajectory (CSV of bins500 export or a YAML mapping, SBET, ROS bag): the errors "
                 "are computed against it where the recording has no truth (docs/reference.md).",
    "format": "csv, sbet or ros (default: from the file name).",
    "lever": "Reference point relative to the IMU, IMU axes X,Y,Z [m] (default 0,0,0).",
    "time_offset": "Added to the reference's time stamps [s].",
    "topic": "ROS bag: the Odometry or NavSatFix topic (default: the only one).",
    "origin": "ROS Odometry: the ENU origin of its frame LAT,LON,H [deg, deg, m].",
}


def _version(value: bool) -> None:
    if value:
        from bins500_graph._version import __version__

        typer.echo(f"bins500-graph {__version__}")
        raise typer.Exit()


@app.callback()
def _main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress to stderr."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars (they are shown only when stderr "
                                                                  "is a terminal)."),
          version: Optional[bool] = typer.Option(None, "--version", callback=_version, is_eager=True,
                                                 help="Print the version and exit.")):
    _STATE["quiet"] = quiet
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


@app.command()
def simulate(
    profile: str = typer.Option("demo", help="demo, figure8, straight, static, sine, walk, spin or hills."),
    duration: Optional[float] = typer.Option(None, help="Total duration [s]; lengthens or cuts the profile."),
    align_s: Optional[float] = typer.Option(None, "--align-s", help="Initial standstill for alignment [s]."),
    imu_rate: float = typer.Option(1000.0, "--imu-rate", help="IMU rate [Hz]."),
    gnss_rate: float = typer.Option(1.0, "--gnss-rate", help="GNSS rate [Hz]."),
    origin: Optional[str] = typer.Option(None, help="Start point LAT,LON,H [deg, deg, m]."),
    seed: int = typer.Option(0, help="Random seed."),
    ideal: bool = typer.Option(False, help="Turn every sensor and GNSS error off."),
    sensor: str = typer.Option("bins500", help="Sensor preset: bins500 (FOG), navgrade (FOG, identity factory calibration, RTK) or mems (tactical MEMS)."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    json_out: bool = typer.Option(False, "--json", help="Print the recording's info as JSON."),
    unit_seed: Optional[int] = typer.Option(None, "--unit-seed", help="Seed of the unit's true calibration (drives with one unit seed are one unit); default: --seed."),
    temp_offset: float = typer.Option(0.0, "--temp-offset", help="Added to the preset's temperature law [deg C]."),
):
    """Simulate a drive with exact kinematics on the rotating WGS-84 Earth."""
    _run("simulate", profile=profile, duration=duration, align_s=align_s, imu_rate=imu_rate,
         gnss_rate=gnss_rate, origin=origin, seed=seed, ideal=ideal, sensor=sensor, output=output,
         json_out=json_out, unit_seed=unit_seed, temp_offset=temp_offset)


@import_app.command("rtklib")
def import_rtklib(
    imu: Path = typer.Option(..., help="IMU CSV (ax ay az [g], gx gy gz [deg/s], tick [ms])."),
    imu_tag: Path = typer.Option(..., "--imu-tag", help="RTKLIB time-tag file of the IMU CSV."),
    gnss: Path = typer.Option(..., help="RTKLIB solution file (.pos)."),
    installation: Optional[Path] = typer.Option(None, help="Installation YAML (mounting, lever arms, time offset, heights)."),
    time_offset: Optional[float] = typer.Option(None, "--time-offset", help="Added to IMU times [s] (overrides YAML)."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Import an RTKLIB-logged drive (raw IMU CSV + time tag + .pos solution)."""
    _run("import_rtklib", imu=imu, imu_tag=imu_tag, gnss=gnss, installation=installation,
         time_offset=time_offset, output=output, force=force)


@import_app.command("csv")
def import_csv(
    mapping: Path = typer.Option(..., help="YAML describing the files, columns and units."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Import IMU and GNSS CSV logs described by a small YAML mapping."""
    _run("import_csv", mapping=mapping, output=output, force=force)


@import_app.command("ros2")
def import_ros2(
    bag: Path = typer.Argument(..., help="ROS bag: a ROS 2 .mcap file, a ROS 2 bag folder or .db3 file, "
                                              "or a ROS 1 .bag (told apart by content)."),
    imu_topic: Optional[str] = typer.Option(None, help="sensor_msgs/msg/Imu topic (default: the only one)."),
    fix_topic: Optional[str] = typer.Option(None, help="sensor_msgs/msg/NavSatFix topic (default: the only one)."),
    vel_topic: Optional[str] = typer.Option(None, help="geometry_msgs/msg/TwistWithCovarianceStamped topic "
                                                       "(default: the only one)."),
    installation: Optional[Path] = typer.Option(None, help="Installation YAML (mounting, lever arm, time offset, "
                                                           "heights)."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Import a ROS 2 (MCAP, .db3) or ROS 1 (.bag) bag: Imu, NavSatFix, optional TwistWithCovarianceStamped."""
    _run("import_ros2", bag=bag, imu_topic=imu_topic, fix_topic=fix_topic, vel_topic=vel_topic,
         installation=installation, output=output, force=force)


@import_app.command("ulog")
def import_ulog(
    ulog_file: Path = typer.Argument(..., help="PX4 ULog flight log (.ulg)."),
    installation: Optional[Path] = typer.Option(None, help="Installation YAML (mounting, lever arm, time offset, "
                                                           "GNSS height reference)."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Import a PX4 ULog: sensor_combined IMU, vehicle_gps_position / sensor_gps fixes, on UTC from GPS time."""
    _run("import_ulog", ulog_file=ulog_file, installation=installation, output=output, force=force)


@import_app.command("onav")
def import_onav(
    folder: Optional[Path] = typer.Argument(None, help="HGuide n380 drive folder (n380-imu-nav.csv[.zip], ...)."),
    drive: Optional[str] = typer.Option(None, help="A drive of the installed onavdata package, by folder name."),
    installation: Optional[Path] = typer.Option(None, help="Installation YAML (mounting, lever arm)."),
    reference: Optional[Path] = typer.Option(None, help="Also write the unit's own solution (.parquet)."),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Import a Honeywell HGuide n380 drive as published in the onavdata package."""
    _run("import_onav", folder=folder, drive=drive, installation=installation, reference=reference,
         output=output, force=force)


@import_app.command("reference")
def import_reference(
    recording: Path = typer.Argument(..., help="Recording (.mcap) to copy with the reference added."),
    reference: Path = typer.Option(..., help=REFERENCE_HELP["reference"]),
    reference_format: Optional[str] = typer.Option(None, "--reference-format", help=REFERENCE_HELP["format"]),
    reference_lever: Optional[str] = typer.Option(None, "--reference-lever", help=REFERENCE_HELP["lever"]),
    reference_time_offset: float = typer.Option(0.0, "--reference-time-offset", help=REFERENCE_HELP["time_offset"]),
    reference_topic: Optional[str] = typer.Option(None, "--reference-topic", help=REFERENCE_HELP["topic"]),
    reference_origin: Optional[str] = typer.Option(None, "--reference-origin", help=REFERENCE_HELP["origin"]),
    output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Copy a recording with a reference trajectory as its /reference channel (the input is not modified)."""
    _run("import_reference", recording=recording, output=output, force=force,
         reference=_reference_options(reference, reference_format, reference_lever, reference_time_offset,
                                           reference_topic, reference_origin))


@app.command()
def inject(
    recording: Path = typer.Argument(..., help="Recording (.mcap) whose raw increments are changed (not modified)."),
    output: Path = typer.Option(..., "-o", "--output", help="Injected recording to write (.mcap)."),
    change: Optional[Path] = typer.Option(None, "--change", help="YAML mapping of calibration parameters in "
                                          "their units (gyro_bias_z_dph: 0.5, accel_scale_x_ppm: 300, ...)."),
    settings: Optional[list[str]] = typer.Option(None, "--set", help="NAME=VALUE, repeatable (overrides --change)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output."),
):
    """Apply a known bias, scale-factor and misalignment change to a recording's raw increments."""
    _run("inject", recording=recording, output=output, change=change, settings=settings, force=force)


@app.command()
def info(
    recording: Path = typer.Argument(..., help="Recording (.mcap)."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Channels, rates, duration, gaps, GNSS availability and sanity checks of a recording."""
    _run("info", recording=recording, json_out=json_out)


@app.command()
def forward(
    recording: Path = typer.Argument(..., help="Recording (.mcap)."),
    config: Optional[Path] = typer.Option(None, help="Filter/prefilter configuration YAML."),
    calib: Optional[Path] = typer.Option(None, help="Calibration file (default: the recording's factory snapshot)."),
    model: Optional[str] = typer.Option(None, help="Error model: phi or bins500-17 (default: the config's filter.model, phi)."),
    no_gnss: bool = typer.Option(False, "--no-gnss", help="Free-inertial replay (no GNSS updates)."),
    init: Optional[str] = typer.Option(None, help="'truth' to start from the true initial state."),
    method: Optional[str] = typer.Option(None, help="Strapdown integration method (overrides config)."),
    imu_rate: Optional[float] = typer.Option(None, "--imu-rate", help="Decimate the IMU to this rate [Hz]."),
    out: Path = typer.Option(..., "--out", help="Run folder."),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json."),
    reference: Optional[Path] = typer.Option(None, help=REFERENCE_HELP["reference"]),
    reference_format: Optional[str] = typer.Option(None, "--reference-format", help=REFERENCE_HELP["format"]),
    reference_lever: Optional[str] = typer.Option(None, "--reference-lever", help=REFERENCE_HELP["lever"]),
    reference_time_offset: float = typer.Option(0.0, "--reference-time-offset", help=REFERENCE_HELP["time_offset"]),
    reference_topic: Optional[str] = typer.Option(None, "--reference-topic", help=REFERENCE_HELP["topic"]),
    reference_origin: Optional[str] = typer.Option(None, "--reference-origin", help=REFERENCE_HELP["origin"]),
    tune: Optional[str] = typer.Option(None, "--tune", help="auto: identify the noise from the drive's standstills before the run (default: the config's filter.tune, none)."),
):
    """Replay the forward navigation (prefilter, strapdown, alignment, Kalman filter)."""
    _run("forward", recording=recording, config=config, calib=calib, model=model, no_gnss=no_gnss,
         init=init, method=method, imu_rate=imu_rate, out=out, json_out=json_out, tune=tune,
         reference=_reference_options(reference, reference_format, reference_lever, reference_time_offset,
                                           reference_topic, reference_origin))


@app.command()
def calibrate(
    recordings: List[Path] = typer.Argument(..., help="Recording(s) (.mcap); several drives of one unit give one "
                                                      "joint calibration."),
    calib: Path = typer.Option(..., help="Factory calibration file."),
    output: Path = typer.Option(..., "-o", "--output", help="Refined calibration file to write."),
    config: Optional[Path] = typer.Option(None, help="Filter/prefilter/smoother configuration YAML."),
    force: bool = typer.Option(False, help="Overwrite an existing calibration file."),
    out: Path = typer.Option(..., "--out", help="Run folder."),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes for the drives of a joint calibration."),
    outer_iterations: int = typer.Option(1, "--outer-iterations", min=1, help="Joint calibration: passes over the drives (2: re-solve each drive primed at the joint estimate)."),
    tune: Optional[str] = typer.Option(None, "--tune", help="auto: identify the noise from the drive's standstills before the run (default: the config's filter.tune, none)."),
    plan: Optional[Path] = typer.Option(None, "--plan", help="A bins500 plan run folder of this route: predicted sigmas beside the achieved ones (one recording)."),
):
    """Smooth the drive(s) and write the refined, observability-gated calibration file (joint over several drives)."""
    if plan is not None and len(recordings) > 1:
        raise typer.BadParameter("--plan compares one drive with its planned route; give one recording", param_hint="--plan")
    if tune is not None and len(recordings) > 1:
        raise typer.BadParameter("--tune identifies one drive's noise; give one recording or tune each drive's config",
                                 param_hint="--tune")
    if len(recordings) == 1:
        _run("calibrate", recording=recordings[0], calib=calib, output=output, config=config, force=force,
             out=out, json_out=json_out, plan=plan, tune=tune)
    else:
        _run("calibrate_joint", recordings=recordings, calib=calib, output=output, config=config, force=force,
             out=out, json_out=json_out, workers=workers, outer_iterations=outer_iterations)


@app.command()
def plan(
    route: Optional[Path] = typer.Argument(None, help="Planned route: a recording (.mcap; its truth, else its forward solution, is the trajectory) or a trajectory CSV (time_s, lat_deg/lon_deg/height_m or north_m/east_m/up_m, optional heading_deg; docs/calibration-planning.md)."),
    profile: Optional[str] = typer.Option(None, help="Simulated route: demo, figure8, straight, static, sine, walk, spin or hills."),
    duration: Optional[float] = typer.Option(None, help="Duration of the simulated route [s]."),
    calib: Path = typer.Option(..., help="The unit's (factory) calibration file: its sigmas are the priors."),
    config: Optional[Path] = typer.Option(None, help="Filter/prefilter/smoother configuration YAML (the unit's noise, the gate)."),
    out: Path = typer.Option(..., "--out", help="Run folder."),
    imu_rate: float = typer.Option(20.0, "--imu-rate", help="IMU rate of the simulated route and manoeuvres [Hz]."),
    seed: int = typer.Option(0, help="Seed of the simulated route."),
    sensor: str = typer.Option("bins500", help="Sensor preset of the simulated route and manoeuvres."),
    manoeuvres: bool = typer.Option(True, help="Rank the candidate manoeuvres (figure-eights, a stop, turns in place, hills)."),
    origin: Optional[str] = typer.Option(None, help="LAT_DEG,LON_DEG,H_M: the origin of a local (north_m/east_m/up_m) route CSV (default: the simulator's)."),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json."),
):
    """Predict each calibration parameter's posterior sd and gate verdict for a route, without a solve."""
    origin_t = None
    if origin is not None:
        try:
            origin_t = tuple(float(v) for v in origin.split(","))
        except ValueError:
            origin_t = ()
        if len(origin_t) != 3:
            raise typer.BadParameter("give LAT_DEG,LON_DEG,H_M", param_hint="--origin")
    _run("plan", route=route, profile=profile, duration=duration, calib=calib, config=config, out=out,
         json_out=json_out, imu_rate=imu_rate, seed=seed, sensor=sensor, manoeuvres=manoeuvres, origin=origin_t)


@app.command()
def evaluate(
    recording: Path = typer.Argument(..., help="Recording (.mcap)."),
    calib: Optional[Path] = typer.Option(None, help="Calibration file the prefilter applies (default: the "
                                                    "recording's factory snapshot)."),
    config: Optional[Path] = typer.Option(None, help="Filter/prefilter/smoother configuration YAML."),
    model: Optional[str] = typer.Option(None, help="Error model: phi or bins500-17 (default: the config's filter.model, phi)."),
    outage: Optional[float] = typer.Option(None, help="Outage length [s]."),
    period: Optional[float] = typer.Option(None, help="Outage period [s]."),
    out: Path = typer.Option(..., "--out", help="Run folder to write (summary.json, result tables)."),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json."),
    smoother: bool = typer.Option(True, "--smoother/--no-smoother", help="Also run the smoothed half."),
    reference: Optional[Path] = typer.Option(None, help=REFERENCE_HELP["reference"]),
    reference_format: Optional[str] = typer.Option(None, "--reference-format", help=REFERENCE_HELP["format"]),
    reference_lever: Optional[str] = typer.Option(None, "--reference-lever", help=REFERENCE_HELP["lever"]),
    reference_time_offset: float = typer.Option(0.0, "--reference-time-offset", help=REFERENCE_HELP["time_offset"]),
    reference_topic: Optional[str] = typer.Option(None, "--reference-topic", help=REFERENCE_HELP["topic"]),
    reference_origin: Optional[str] = typer.Option(None, "--reference-origin", help=REFERENCE_HELP["origin"]),
    tune: Optional[str] = typer.Option(None, "--tune", help="auto: identify the noise from the drive's standstills before the run (default: the config's filter.tune, none)."),
    workers: int = typer.Option(0, "--workers", min=0,
                                help="Processes for the masked runs of the protocol (0: every core; 1: none)."),
):
    """Run the outage protocol for the forward (and smoothed) solutions."""
    _run("evaluate", recording=recording, calib=calib, config=config, model=model, outage=outage,
         period=period, out=out, json_out=json_out, smoother=smoother, tune=tune,
         reference=_reference_options(reference, reference_format, reference_lever, reference_time_offset,
                                      reference_topic, reference_origin), workers=workers)


@app.command()
def report(
    run_dir: Path = typer.Argument(..., help="Run folder."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="HTML file to write (default: "
                                                                     "RUN/report.html)."),
):
    """Write the HTML accuracy report of a run."""
    _run("report", run_dir=run_dir, output=output)


@app.command()
def export(
    run_dir: Path = typer.Argument(..., help="Run folder (bins500 forward, evaluate or calibrate)."),
    fmt: str = typer.Option(..., "--format", help="csv, kml, gpx, sbet or geojson (docs/export.md)."),
    solution: Optional[str] = typer.Option(None, help="forward or smoothed (default: smoothed when the run has "
                                                      "one, else forward)."),
    output: Path = typer.Option(..., "-o", "--output", help="File to write."),
    force: bool = typer.Option(False, help="Overwrite an existing output."),
):
    """Write a run's trajectory for maps, spreadsheets and lidar tools (CSV, KML, GPX, SBET, GeoJSON)."""
    _run("export", run_dir=run_dir, fmt=fmt, solution=solution, output=output, force=force)


@app.command()
def sweep(
    matrix: Path = typer.Argument(..., help="Sweep matrix YAML."),
    out: Path = typer.Option(..., "--out", help="Sweep folder to write (store, comparison table, report)."),
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address tcp://HOST:PORT."),
):
    """Replay recordings over a matrix of algorithm variants."""
    _run("sweep", matrix=matrix, out=out, scheduler=scheduler)


@app.command()
def identify(
    recording: Path = typer.Argument(..., help="Recording (.mcap)."),
    out: Path = typer.Option(..., "--out", help="Run folder to write (identify.json, Allan deviations)."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Filter-configuration YAML to write."),
    bias_history: Optional[Path] = typer.Option(None, "--bias-history",
                                                help="Smoothed bias history (parquet) to fit the drift model on."),
    calibrate_run: Optional[Path] = typer.Option(None, "--calibrate-run",
                                                 help="bins500 calibrate run folder (its smoothed_bias.parquet)."),
    innovations: bool = typer.Option(True, "--innovations/--no-innovations",
                                     help="Drift density the standstills do not bound: from the forward filter's "
                                          "GNSS innovations over the drive (one forward pass per candidate)."),
):
    """Identify the noise and drift model of the sensors from the drive."""
    _run("identify", recording=recording, out=out, output=output, bias_history=bias_history,
         calibrate_run=calibrate_run, innovations=innovations)


@app.command()
def demo(out: Path = typer.Option(Path("runs/demo"), "--out", help="Run folder of the demo.")):
    """The calibration loop on two simulated drives of one unit (simulated once if absent): calibrate on the first,
    evaluate the second with the factory and the refined file, write the report; print factory vs refined."""
    _run("demo", out=out)


#: glibc ``mallopt`` parameters and the values the command-line process sets (``_keep_large_blocks``)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 32 * 2 ** 20
TRIM_THRESHOLD_BYTES = 128 * 2 ** 20


def _keep_large_blocks() -> None:
    """Let glibc's allocator reuse the blocks of the IMU-length arrays instead of mapping fresh pages for each.

    A 1 h 1 kHz drive makes many short-lived arrays of 3.6 M samples (29 MB a column).  glibc serves blocks
    above its mmap threshold (dynamic, at most 32 MB) with a fresh ``mmap`` and unmaps them on free, so every
    such temporary pays a page fault per 4 kB page on first touch: a 1 h ``calibrate`` took 1.0 M minor
    faults and 2.4 s of system time.  Blocks up to 32 MiB from the heap, and at most 128 MiB of free heap kept
    before trimming: 0.50 M faults, 1.3 s of system time, peak RSS +5 % (docs/benchmarks.md, "Allocator").
    Only this process (the command line), only glibc; ``BINS500_MALLOC_DEFAULTS=1`` keeps glibc's behaviour.
    Results are unchanged: only where the memory comes from."""
    if os.environ.get("BINS500_MALLOC_DEFAULTS") == "1" or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt): nothing to tune
        return
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)


def main() -> None:
    """Console-script entry point."""
    _keep_large_blocks()
    app(prog_name="bins500")


if __name__ == "__main__":
    main()
