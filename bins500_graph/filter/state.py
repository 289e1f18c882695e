"""Named error-state layouts of the forward filter (phi-angle model, local-level NED).

The error state is addressed by name, never by bare offsets.  Blocks (all 3-vectors unless noted):

``pos``   position error, NED metres: computed minus true (north, east, down).
``vel``   velocity error ``vel_n`` computed minus true [m/s].
``att``   attitude error phi [rad]: ``R_nb_computed = (I - [phi x]) R_nb_true`` (Titterton 12.2).
``bg``    residual gyro bias [rad/s] not yet compensated (true minus compensated).
``ba``    residual accelerometer bias [m/s^2].
``sg``    residual gyro scale-factor errors (dimensionless).
``sa``    residual accelerometer scale-factor errors.
``mg``    residual gyro misalignments (dimensionless, ``M[i, j]`` pairs, see below).
``ma``    residual accelerometer misalignments.

``mount``  residual mounting angles of ``R_vb`` (2: pitch, yaw about the vehicle's y and z axes) [rad]:
          ``R_vb,true = Exp([0, pitch, yaw]) R_vb,estimated`` (the non-holonomic constraint's boresight).
``odo``    residual odometer scale-factor error (1, dimensionless): ``speed = (1 + k) v_ref``.
``lever``  residual lever arm from the IMU origin to the vehicle reference point, IMU axes [m], true minus
          estimated: where the recording does not give the reference point (the constraint's lateral
          velocity ``omega x l`` in turns tells it).

Sensor blocks hold the *remaining* sensor error (the model ``raw = (I + E) u + b`` of
:mod:`bins500_graph.calibration.model`, residual after the compensation already applied): the filter
feeds each estimate back into the compensation and resets the block to zero (closed loop).

Named state sets (the ``state_set`` key of ``filter.yaml``; the sweep's "15, 21, 27 states; with or
without misalignments"):

==================  ====  =====================================================================
``nav15``           15    pos, vel, att, bg, ba
``scale21``         21    nav15 + gyro and accelerometer scale factors
``scale_misalign27`` 27   scale21 + the 6 gyro misalignments (xy xz yx yz zx zy)
``misalign27``       27    nav15 + all 12 misalignments (no scale factors)
``scale_zmisalign29`` 29  scale21 + the misalignments that involve z, both triads (xz yz zx zy):
                          the ones car driving makes observable (DESIGN.md pitfall 7)
``full33``          33    scale21 + all 12 misalignments (every calibration parameter but the thermal ones)
==================  ====  =====================================================================

The land-vehicle blocks ``mount``, ``odo`` and ``lever`` (the ``aiding`` of :func:`layout`) follow the sensor blocks
of any state set, only where the run uses the constraint or the odometer (``docs/land-vehicle-aiding.md``).

References
----------
Titterton, D., Weston, J. (2004). Strapdown Inertial Navigation Technology, 2nd ed., ch. 12.
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., section 14.2 (local-navigation-frame error states).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bins500_graph.calibration.model import MISALIGN_PAIRS
from bins500_graph.base.errors import Bins500Error

MISALIGN_NAMES = ("xy", "xz", "yx", "yz", "zx", "zy")  # order of MISALIGN_PAIRS
#: the navigation errors pos, vel, att at the front of every phi layout (the NED coordinates in which
#: every error model reports its covariance, ``ErrorModel.P_ned``)
NAV_ERROR_SIZE = 9
ATT_DOWN = 8  # the down attitude error phi_d (minus the heading error) in those coordinates
Z_MISALIGN = ("xz", "yz", "zx", "zy")
#: the land-vehicle augmentation: block name -> component labels
AIDING_BLOCKS = {"mount": ("pitch", "yaw"), "odo": ("scale",), "lever": ("x", "y", "z")}

STATE_SETS: dict[str, dict[str, tuple[str, ...]]] = {
    "nav15": {"scale": (), "mg": (), "ma": ()},
    "scale21": {"scale": ("sg", "sa"), "mg": (), "ma": ()},
    "scale_misalign27": {"scale": ("sg", "sa"), "mg": MISALIGN_NAMES, "ma": ()},
    "scale_zmisalign29": {"scale": ("sg", "sa"), "mg": Z_MISALIGN, "ma": Z_MISALIGN},
    "misalign27": {"scale": (), "mg": MISALIGN_NAMES, "ma": MISALIGN_NAMES},
    "full33": {"scale": ("sg", "sa"), "mg": MISALIGN_NAMES, "ma": MISALIGN_NAMES},
}


@dataclass(frozen=True)
class StateLayout:
    """Offsets of the named blocks of one state set.

    Attributes
    ----------
    name : str
    size : int
    blocks : dict of name -> slice  (``pos vel att bg ba`` always; ``sg sa mg ma`` when present)
    mg_pairs, ma_pairs : (k, 2) int arrays  the ``(row, col)`` of each misalignment state, in order
    labels : tuple of str  one label per state (``att_d``, ``mg_xz`` ...)
    """

    name: str
    size: int
    blocks: dict[str, slice] = field(default_factory=dict)
    mg_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    ma_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    mg_names: tuple[str, ...] = ()
    ma_names: tuple[str, ...] = ()
    labels: tuple[str, ...] = ()
    aiding: tuple[str, ...] = ()  # the land-vehicle blocks present (:data:`AIDING_BLOCKS`), in order

    def __getitem__(self, block: str) -> slice:
        return self.blocks[block]

    def has(self, block: str) -> bool:
        """Whether the layout carries ``block``."""
        return block in self.blocks

    def start(self, block: str) -> int:
        """First index of a block, -1 when absent (for numba kernels)."""
        return self.blocks[block].start if block in self.blocks else -1


def layout(name: str, aiding: tuple[str, ...] = ()) -> StateLayout:
    """The :class:`StateLayout` of a named state set (see the module docstring), with the land-vehicle
    blocks ``aiding`` (names of :data:`AIDING_BLOCKS`) after the sensor blocks."""
    if name not in STATE_SETS:
        raise Bins500Error(f"unknown state_set {name!r}; known: {sorted(STATE_SETS)}")
    unknown = [a for a in aiding if a not in AIDING_BLOCKS]
    if unknown:
        raise Bins500Error(f"unknown land-vehicle state block(s) {unknown}; known: {sorted(AIDING_BLOCKS)}")
    aiding = tuple(a for a in AIDING_BLOCKS if a in aiding)
    spec = STATE_SETS[name]
    blocks: dict[str, slice] = {}
    labels: list[str] = []
    offset = 0

    def add(block: str, comps):
        nonlocal offset
        blocks[block] = slice(offset, offset + len(comps))
        labels.extend(f"{block}_{c}" for c in comps)
        offset += len(comps)

    add("pos", ("n", "e", "d"))
    add("vel", ("n", "e", "d"))
    add("att", ("n", "e", "d"))
    add("bg", ("x", "y", "z"))
    add("ba", ("x", "y", "z"))
    for block in spec["scale"]:
        add(block, ("x", "y", "z"))
    pairs = {}
    for block in ("mg", "ma"):
        names = spec[block]
        if names:
            add(block, names)
        pairs[block] = np.array([MISALIGN_PAIRS[MISALIGN_NAMES.index(n)] for n in names],
                                dtype=np.int64).reshape(-1, 2)
    for block in aiding:
        add(block, AIDING_BLOCKS[block])
    return StateLayout(name=name, size=offset, blocks=blocks, mg_pairs=pairs["mg"], ma_pairs=pairs["ma"],
                       mg_names=tuple(spec["mg"]), ma_names=tuple(spec["ma"]), labels=tuple(labels), aiding=aiding)
