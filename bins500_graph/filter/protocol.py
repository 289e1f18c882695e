"""The error-model protocol: what the forward driver asks of an error model, and the measurement kinds.

The cyclogram (:mod:`bins500_graph.filter.driver`: initialisation, alignment, GNSS epochs, IMU gaps,
clock diagnostic, modes, result) is written once against :class:`ErrorModel`.  Two models implement
it, each a package of its own that imports neither the other nor the driver (an import-linter
independence contract in ``pyproject.toml``):

``phi`` (:mod:`bins500_graph.filter.phi`)
    the NED phi-angle error model with the state sets of :mod:`bins500_graph.filter.state`;
``bins500-17`` (:mod:`bins500_graph.filter.wander17`)
    the BINS-500 17-state wander-azimuth model (docs/bins500-17-state.md).

What an error model provides (the methods and attributes of :class:`ErrorModel`):

- propagation: :meth:`~ErrorModel.run_to` a sample index (strapdown, covariance, outputs in compiled
  kernels; never a per-sample Python loop), :meth:`~ErrorModel.skip_to`;
- measurement rows: :meth:`~ErrorModel.measure` turns a measurement (one of the dataclasses below,
  each with its ``kind``) into ``z, H, R`` in the model's coordinates (:class:`Rows`);
- feedback: :meth:`~ErrorModel.inject` a correction (closed loop), :meth:`~ErrorModel.constrain`
  after an update attempt;
- the common frame: :meth:`~ErrorModel.nav_ned` (``strapdown.ned.NAV_*`` state) and
  :attr:`~ErrorModel.P_ned`, the covariance in the phi model's coordinates (NED position [m], NED
  velocity [m/s], phi [rad], then the sensor blocks), and :meth:`~ErrorModel.set_from_ned`, the
  inverse;
- :meth:`~ErrorModel.snapshot` / :meth:`~ErrorModel.restore`, :meth:`~ErrorModel.add_nav_variance`
  (NED variances, e.g. across an IMU gap), :meth:`~ErrorModel.variance_bounds` (divergence guard);
- optional alignment capabilities (class attributes): ``in_motion_alignment_by`` (the name of the
  model whose in-motion alignment this one takes over by :meth:`~ErrorModel.take_over`),
  ``reinit_heading_from_course`` (the heading re-initialisation after a static alignment that could
  not gyrocompass, :func:`bins500_graph.filter.initialise.reinit_heading_from_course`),
  ``bound_initial_attitude_sd`` (the static alignment bounds its attitude sigma by
  ``robust.att_sd_max_rad``).

The bookkeeping both models share (IMU samples, cadence, compensation, output buffers, snapshots)
is :class:`bins500_graph.filter.model_base.ModelBase`.

Adding a measurement kind (the documented way)
----------------------------------------------
A new observation (non-holonomic constraint, zero velocity at stops, odometer, ...) is

1. a frozen dataclass here with a ``kind`` (the name in the innovation table) and the measured
   values in SI;
2. one function per model, ``def rows_<kind>(model, obs) -> Rows``, registered in that model's
   ``MEASUREMENTS`` dict (``filter/phi/measurements.py``, ``filter/wander17/measurements.py``);
3. a call where the cyclogram takes it: ``update(model, updater, monitor, recorder, t_s, obs)``
   (:func:`bins500_graph.filter.update.update`) in the driver or the alignment.

The gating, the Joseph update, the innovation record, the consistency monitor and the clock
diagnostic come with :func:`~bins500_graph.filter.update.update`; a model without the kind raises
``Bins500Error`` naming it.  ``docs/architecture.md`` works an example through.

Adding an error model
---------------------
A package ``filter/<name>/`` with a class deriving from :class:`~bins500_graph.filter.model_base.ModelBase`
(its kernels, ``MEASUREMENTS`` for every kind above, the conversions to and from the NED
coordinates), registered in :data:`bins500_graph.filter.driver.ERROR_MODELS` and in the
``filter.model`` choices of ``data/config/filter.yaml``; the independence contract gets its name.

References
----------
Groves, P. D. (2013), sections 14.1-14.3 (the integration architecture: one error-state filter,
measurement models by type).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from bins500_graph.config.filter import FilterSettings, RobustSettings
from bins500_graph.filter.state import StateLayout


@dataclass(frozen=True)
class Rows:
    """One measurement in a model's coordinates: innovation ``z`` (m,) (computed minus measured),
    ``H`` (m, n), ``R`` (m, m); ``clock_u`` (m,), the innovation's response to a GNSS time-tag offset
    per second of offset (:mod:`bins500_graph.filter.clock`), None for a non-GNSS measurement."""

    z: np.ndarray
    H: np.ndarray
    R: np.ndarray
    clock_u: np.ndarray | None = None


# --------------------------------------------------------------------------------------------------
# measurement kinds

@dataclass(frozen=True)
class GnssPosition:
    """Antenna position fix at ``t_s`` [s] (between IMU samples: extrapolated by the velocity)."""

    kind: ClassVar[str] = "gnss_pos"
    lat: float  # [rad]
    lon: float  # [rad]
    h: float  # ellipsoidal height [m]
    sd_n: np.ndarray  # (3,) NED sigma [m] (receiver sigma scaled and floored)
    t_s: float
    lever_b: np.ndarray  # (3,) IMU to antenna in b [m]


@dataclass(frozen=True)
class GnssVelocity:
    """Antenna velocity fix (lever arm x angular rate)."""

    kind: ClassVar[str] = "gnss_vel"
    vel_n: np.ndarray  # (3,) NED [m/s]
    sd_n: np.ndarray  # (3,) NED sigma [m/s]
    acc_n: np.ndarray  # (3,) antenna acceleration NED [m/s^2] (the clock diagnostic's sensitivity)
    lever_b: np.ndarray  # (3,) [m]


@dataclass(frozen=True)
class ZeroVelocity:
    """The vehicle stands still: velocity zero with sigma ``sd_mps``."""

    kind: ClassVar[str] = "zupt"
    sd_mps: float


@dataclass(frozen=True)
class KnownPosition:
    """The IMU stands at a known point (the alignment point)."""

    kind: ClassVar[str] = "align_pos"
    lat: float  # [rad]
    lon: float  # [rad]
    h: float  # [m]
    sd_m: float


@dataclass(frozen=True)
class EarthRate:
    """The paper's observation (1): the gyro integral since the last reset of the accumulators
    (``acc``, :data:`bins500_graph.filter.kernels.ACC_SIZE`) against the Earth's rotation; sigma
    ``noise_scale * arw * sqrt(T)``."""

    kind: ClassVar[str] = "earth_rate"
    arw: float  # [rad/sqrt(s)]
    noise_scale: float


@dataclass(frozen=True)
class NonHolonomic:
    """The non-holonomic constraint of a land vehicle: the lateral and vertical velocities of the vehicle's
    reference point vanish, ``[R_vb (R_bn v_n + omega_nb_b x l_b)]_y,z = 0``, through the mounting estimate
    in force (``Compensation.R_vb`` of the recorded ``R_vb``) and the lever arm ``l_b``."""

    kind: ClassVar[str] = "nhc"
    R_vb: np.ndarray  # (3, 3) the recorded IMU-to-vehicle rotation
    lever_b: np.ndarray  # (3,) IMU origin to the vehicle reference point, IMU axes [m]
    omega_ib_b: np.ndarray  # (3,) compensated angular rate (a short window's mean) [rad/s]
    sd_mps: np.ndarray  # (2,) lateral, vertical sigma [m/s]


@dataclass(frozen=True)
class OdometerSpeed:
    """A wheel-speed sample: ``speed = (1 + k) [R_vb (R_bn v_n + omega_nb_b x l_b)]_x``, the forward speed of
    the reference point with the odometer scale-factor error ``k`` (``Compensation.odo_scale`` plus the
    ``odo`` state where the layout has it)."""

    kind: ClassVar[str] = "odometer"
    speed_mps: float  # measured, signed [m/s]
    sd_mps: float
    R_vb: np.ndarray  # (3, 3) the recorded IMU-to-vehicle rotation
    lever_b: np.ndarray  # (3,) IMU origin to the vehicle reference point, IMU axes [m]
    omega_ib_b: np.ndarray  # (3,) compensated angular rate [rad/s]


@dataclass(frozen=True)
class ZeroAngularRate:
    """At a standstill the gyros measure the Earth rate and their bias: ``z = omega_ib_b - R_bn omega_ie_n``
    (compensated, mean over the standstill interval) with sigma ``sd_rps`` per axis."""

    kind: ClassVar[str] = "zaru"
    omega_ib_b: np.ndarray  # (3,) compensated angular rate, the interval's mean [rad/s]
    sd_rps: float


# --------------------------------------------------------------------------------------------------
# the protocol

class ErrorModel(Protocol):
    """The interface of an error model (module docstring); implemented on top of
    :class:`~bins500_graph.filter.model_base.ModelBase`."""

    name: ClassVar[str]
    in_motion_alignment_by: ClassVar[str | None]
    reinit_heading_from_course: ClassVar[bool]
    bound_initial_attitude_sd: ClassVar[bool]

    settings: FilterSettings
    layout: StateLayout  # the model's own error state
    ned_layout: StateLayout  # the phi coordinates of P_ned and of the outputs
    n: int  # len(layout)
    n_nav: int  # navigation errors at the front of the model's state (the monitor inflates them)
    t: np.ndarray
    dt: np.ndarray
    k: int  # next IMU sample to process
    P: np.ndarray  # (n, n) model coordinates, updated in place by the updater
    F: np.ndarray  # (n, n) continuous-time system matrix of the last covariance chunk
    acc: np.ndarray  # (ACC_SIZE,) accumulators of the Earth-rate observation
    sd0: np.ndarray  # (n,) sigma at initialisation (floor of the updater)
    comp: Any  # bins500_graph.filter.sensors.Compensation

    def run_to(self, i1: int) -> None: ...

    def skip_to(self, i1: int) -> None: ...

    def measure(self, obs: Any) -> Rows: ...

    def inject(self, dx: np.ndarray) -> None: ...

    def constrain(self) -> None: ...

    def nav_ned(self) -> np.ndarray: ...

    @property
    def P_ned(self) -> np.ndarray: ...

    @property
    def speed_mps(self) -> float: ...

    def set_from_ned(self, nav_ned: np.ndarray, P_ned: np.ndarray) -> None: ...

    def take_over(self, other: "ErrorModel") -> None: ...

    def add_nav_variance(self, var_ned: np.ndarray) -> None: ...

    def variance_bounds(self, robust: RobustSettings) -> np.ndarray: ...

    def snapshot(self) -> dict: ...

    def restore(self, snap: dict) -> None: ...
