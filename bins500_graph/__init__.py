"""bins500-graph: a replay workbench for BINS-500-class strapdown inertial-satellite navigation.

Conventions (stated once; every module follows them)
----------------------------------------------------
Frames
    ``i``  inertial (ECI), ``e`` Earth-fixed (ECEF, WGS-84), ``n`` local-level navigation frame
    north-east-down (NED), ``b`` IMU body frame forward-right-down (the sensor triad axes after
    calibration), ``v`` vehicle frame forward-right-down, ``a`` GNSS antenna phase centre.
Names
    A vector ``vec`` expressed in frame ``a`` is ``vec_a``; a rotation matrix from ``b`` to ``a``
    is ``R_ab`` (so ``vec_a = R_ab @ vec_b``; GTSAM's ``aRb``); a quaternion names its element
    order, ``q_nb_wxyz`` (scalar first, Hamilton, same rotation as ``R_nb``).
Attitude
    ``roll, pitch, heading`` are the z-y-x Euler angles of ``R_nb = Rz(heading) Ry(pitch) Rx(roll)``;
    heading is wrapped to [-pi, pi); pitch lies in [-pi/2, pi/2].
Position
    Geodetic ``lat, lon`` [rad] and ellipsoidal height ``h`` [m] on WGS-84 in memory.  Heights
    above mean sea level appear only in importers, converted there and flagged in the metadata.
Units
    SI without suffix in memory (rad, m, s, m/s, m/s^2, rad/s).  Anything else carries its unit
    in its name: ``_deg, _dph`` (deg/h), ``_deg_rth`` (deg/sqrt(h)), ``_ppm, _arcsec, _mg, _ug,
    _ns, _hz, _c`` (deg Celsius).  Files (YAML, JSON, MCAP schemas) always name their units, SI
    included (``lever_m``).  Conversions happen once, at load and save, with the named constants
    of :mod:`bins500_graph.base.units`.
Time
    ``t_ns`` int64 nanoseconds in files (MCAP log time); ``t_s`` float64 seconds since the epoch
    ``df.attrs["t0_ns"]`` in memory.  With ``meta.time_system == "gps"`` the epoch counts ns since
    the GPS epoch 1980-01-06T00:00:00 GPST (no leap seconds); ``"utc"``: Unix ns; ``"relative"``:
    an arbitrary zero.  Samples are matched with ``np.searchsorted`` and an explicit
    tolerance, never with float equality.
IMU samples
    In memory the IMU is always a table of increments over the interval that *ends* at ``t_s``:
    ``dt`` [s], ``dtheta_x..z`` [rad] (integral of the angular rate of ``b`` relative to ``i``,
    in ``b``), ``dv_x..z`` [m/s] (integral of specific force in ``b``).  A rate-output sensor is
    converted once at load (``increment = rate * dt``); ``meta.sensor.output`` says which it was.
Column lists
    :mod:`bins500_graph.base.tables` declares ``IMU_COLUMNS, GNSS_COLUMNS, TRUTH_COLUMNS,
    TEMPERATURE_COLUMNS`` and the :class:`~bins500_graph.base.tables.Recording` type, the only thing
    that passes between ``io`` and the processing stages.
State vectors
    Addressed by name (named slices), never by bare offsets.  Note GTSAM orders a bias [acc; gyro].
Errors
    Library code raises :class:`bins500_graph.base.errors.Bins500Error` (one line, naming the file and
    the problem); the CLI maps it to a non-zero exit code without a traceback.

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed. Artech House.
Savage, P. G. (1998). Strapdown inertial navigation integration algorithm design, parts 1 and 2.
*Journal of Guidance, Control, and Dynamics*, 21(1), 19-28 and 21(2), 208-221.
Chernodarov, A. V., Patrikeev, A. P., Korkishko, Yu. N., Fedorov, V. A., Perelyaev, S. E.
Semi-natural testing of the software of the BINS-500 inertial-satellite navigation system on
fibre-optic gyros (the paper this product implements; ``../shared/seed``).
"""

import os

from bins500_graph._version import __version__

__all__ = ["__version__"]


def _numpy_without_huge_pages() -> None:
    """Stop numpy from asking the kernel for transparent huge pages for its large arrays.

    numpy ``madvise``s every array of 4 MB or more for huge pages.  Where the kernel's THP ``defrag``
    setting is ``madvise`` (the Debian default, and the CI machines'), each first touch of such an array
    may stall in direct memory compaction: on a 1 h 1 kHz ``calibrate`` that was 16.3 s of system time
    beside 15.8 s of user time; without the advice 1.9 s (docs/benchmarks.md, "Huge pages").  The
    arrays and results are unchanged; only the kernel's page size for them is.  ``BINS500_NUMPY_HUGEPAGE=1``
    keeps numpy's own behaviour (as does numpy's ``NUMPY_MADVISE_HUGEPAGE`` when it is set).
    """
    if os.environ.get("BINS500_NUMPY_HUGEPAGE") == "1" or "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        return
    try:
        from numpy._core.multiarray import _set_madvise_hugepage
    except ImportError:  # a numpy without the switch: nothing to turn off
        return
    _set_madvise_hugepage(False)


_numpy_without_huge_pages()
