"""Two simulated GNSS receivers, an EKF-like position estimate, and a controller that flies it.

Off by default (``Vehicle(gnss=None)``: the vehicle flies on truth and a GPS glitch only offsets
what it reports, :mod:`mission.vehicle.params`). With ``Vehicle(gnss=GnssOptions(...))`` (or a
dict of its fields) the vehicle simulates what ArduPilot SITL does with a glitched receiver:

- **receivers**: receiver 1 always, receiver 2 when it was *found at boot* and is still on: as
  ArduPilot SITL, ``SIM_GPS2_ENABLE`` and ``GPS2_TYPE`` set live take effect only after a
  reboot (field notes; the vehicle reboots on ``MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN``,
  :mod:`mission.vehicle.sim`), so the receiver is found when both are non-zero at boot
  (:meth:`Gnss.boot`). Until then there is no GPS2_RAW and arming is refused as ArduPilot
  refuses it, for as long as one retries (:func:`second_receiver_refusal`: ``AP_Arming``'s
  ``Arm: GPS 2 still configuring this GPS``, then ``AP_GPS``'s ``GPS 2: was not found``).
  Switching it *off* is live: ``GPS2_TYPE`` 0 (``AP_GPS::update_instance`` gives an instance of
  type 0 NO_GPS at once) or ``SIM_GPS2_ENABLE`` 0 (SITL's simulated receiver stops sending).
  Each gives a fix every ``1 / rate_hz`` simulated s (``SIM_GPS1_HZ`` = 5) with
  seeded white noise of ``noise`` m (1 sigma per horizontal axis, 1.5x vertically). SITL's own
  receivers are noiseless unless told; 0.3 m gives the 2-sigma horizontal scatter of ~0.75 m
  of a good single-frequency receiver. ``SIM_GPS1_GLTCH_X/Y/Z`` (deg, deg, m; or the pre-4.5
  ``SIM_GPS_GLITCH_*``) offset receiver 1 only, as SITL does (field notes).
- **estimate** (the EKF, simplified): the error ``e`` of the estimate follows the selected
  receiver's error with time constant ``ekf_tau``, each fix being gated: a horizontal
  innovation over ``gate`` x ``pos_noise`` (EK3_POS_I_GATE = 500 -> 5 sigma, EK3_POSNE_M_NSE =
  0.5 m) is rejected, and after ``reject_timeout`` s of rejections (EKF3's
  ``gpsRetryTimeNoTAS_ms`` = 7000, no airspeed sensor) the estimate is reset to the receiver.
  The innovation test ratio is what EKF_STATUS_REPORT ``pos_horiz_variance`` (ArduPilot) and
  ESTIMATOR_STATUS ``pos_horiz_ratio`` (PX4) report: above 1 the fix is being rejected.
- **source**: ``GPS_PRIMARY`` (0 / 1) selects the receiver; ``GPS_AUTO_SWITCH`` 0 (use primary)
  or 1 (UseBest: two equal 3D fixes never switch) keep it, 2 (blend) averages both. A change
  of the selected receiver resets the estimate to it (EKF3 resets its position on a GPS
  change), so switching to the healthy receiver removes the glitch from the estimate at once.
- **controller**: the mission is flown on the estimate. The kinematics' position is the
  reference the controller tracks; the controller removes the estimate's error with time
  constant ``settle_tau`` (1 / PSC_POSXY_P, ArduCopter's default 1 /s), so the *true* position
  is ``reference - c`` with ``dc/dt = (e - c) / settle_tau`` and the *estimate* (what
  GLOBAL_POSITION_INT reports) ``reference + e - c``. A glitch g the estimate has taken moves
  the true track by -g within the settling time :attr:`GnssOptions.settling_time`.

The truth leaves the vehicle only through SIMSTATE (164, ardupilotmega), which ArduPilot SITL
also sends: the simulator's own position (see :mod:`mission.vehicle.telemetry`).
No MAVLink here; all times are simulated seconds, all vectors local (east, north, up) metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Callable

import numpy as np

__all__ = ["GnssOptions", "Gnss", "GNSS_PARAMS", "gnss_options", "make_gnss",
           "second_receiver_refusal", "GPS2_NOT_FOUND"]

#: ArduPilot parameters of the second receiver and the source selection (4.7 defaults)
GNSS_PARAMS = {"SIM_GPS2_ENABLE": 0.0, "GPS2_TYPE": 0.0, "GPS_PRIMARY": 0.0, "GPS_AUTO_SWITCH": 1.0}
_M_PER_DEG = math.pi / 180.0 * 6378137.0
#: ArduPilot's refusal while GPS2_TYPE is set and no receiver 2 was found: ``AP_Arming::gps_checks``
#: (``check_failed``, "Arm: " while arming) and ``AP_GPS::broadcast_first_configuration_failure_reason``
GPS2_NOT_FOUND = ("Arm: GPS 2 still configuring this GPS", "GPS 2: was not found")


def second_receiver_refusal(param: Callable[[str], float], found: bool) -> tuple[str, ...]:
    """The pre-arm refusal of a configured second receiver (``GPS2_TYPE`` non-zero) that was not
    ``found`` at boot (:data:`GPS2_NOT_FOUND`); empty otherwise. No waiting cures it: a reboot
    (with the receiver there) or ``GPS2_TYPE`` 0 does."""
    return GPS2_NOT_FOUND if param("GPS2_TYPE") and not found else ()


@dataclass(frozen=True)
class GnssOptions:
    """The simulated receivers, estimator and controller (module docstring; SI units, sim s)."""

    noise: float = 0.3
    rate_hz: float = 5.0
    ekf_tau: float = 0.5
    gate: float = 5.0
    pos_noise: float = 0.5
    reject_timeout: float = 7.0
    settle_tau: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name != "seed" and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"gnss {f.name} must be a finite number >= 0, got {v!r}")
        if not (self.rate_hz > 0 and self.settle_tau > 0):
            raise ValueError("gnss rate_hz and settle_tau must be > 0")

    @property
    def settling_time(self) -> float:
        """Seconds for the controller to take up 98 % of an estimate error (4 time constants)."""
        return 4.0 * self.settle_tau


def gnss_options(value: Any) -> GnssOptions | None:
    """``None`` / a :class:`GnssOptions` / a dict of its fields -> GnssOptions or None."""
    if value is None or isinstance(value, GnssOptions):
        return value
    if value is True:
        return GnssOptions()
    return GnssOptions(**dict(value))


def make_gnss(value: Any, param_server: Any, latitude: float) -> "Gnss | None":
    """The vehicle's :class:`Gnss` for its ``gnss`` option (None: none) on its parameter table
    (:class:`mission.vehicle.params.ParamServer`: values and glitch); ValueError if bad."""
    opts = gnss_options(value)
    if opts is None:
        return None
    ps = param_server
    return Gnss(opts, lambda name: ps.values.get(name, 0.0), ps.glitch, latitude=latitude)


class Gnss:
    """The receivers' and estimator's state (module docstring).

    Parameters
    ----------
    options : GnssOptions
    param : callable ``name -> float`` (the vehicle's parameter table)
    glitch : callable returning receiver 1's glitch ``(deg lat, deg lon, m up)``
    latitude : degrees, for the east-west scale of the glitch
    """

    def __init__(self, options: GnssOptions, param: Callable[[str], float],
                 glitch: Callable[[], tuple[float, float, float]], latitude: float):
        self.o = options
        self._param, self._glitch = param, glitch
        self._cos = max(math.cos(math.radians(latitude)), 1e-6)
        self._rng = np.random.default_rng(options.seed)
        self.t = 0.0
        self._next_fix = 0.0
        self.noise = np.zeros((2, 3))
        self.e = np.zeros(3)                 # estimate - truth
        self.c = np.zeros(3)                 # the controller's correction (truth = ref - c)
        self.ratio = 0.0                     # horizontal innovation test ratio of the last fix
        self.rejected_since: float | None = None
        self.selected = 1
        self.resets = 0
        self.found = False                   # receiver 2 found at the last boot
        self.boot()

    # ------------------------------------------------------------------ configuration
    def boot(self) -> None:
        """A (re)boot: receiver 2 is found if ``SIM_GPS2_ENABLE`` and ``GPS2_TYPE`` are non-zero
        now; the estimator restarts on the vehicle's true position (the caller moves the
        controller's reference there: ``truth(ref)`` before, the new reference after)."""
        self.found = bool(self._param("SIM_GPS2_ENABLE")) and bool(self._param("GPS2_TYPE"))
        self.e, self.c = np.zeros(3), np.zeros(3)
        self.ratio, self.rejected_since = 0.0, None
        self.selected = self.source()

    def second_enabled(self) -> bool:
        """Receiver 2 exists: found at boot and still on (SIM_GPS2_ENABLE and GPS2_TYPE
        non-zero; switching either off is live)."""
        return self.found and bool(self._param("SIM_GPS2_ENABLE")) and bool(self._param("GPS2_TYPE"))

    def source(self) -> int:
        """The receiver the estimate uses: 1, 2, or 3 (blend of both)."""
        if not self.second_enabled():
            return 1
        if int(self._param("GPS_AUTO_SWITCH")) == 2:
            return 3
        return 2 if int(self._param("GPS_PRIMARY")) == 1 else 1

    def glitch_m(self) -> np.ndarray:
        """Receiver 1's glitch in metres (east, north, up)."""
        x, y, z = self._glitch()
        return np.array([y * _M_PER_DEG * self._cos, x * _M_PER_DEG, z])

    def receiver_error(self, i: int) -> np.ndarray:
        """Receiver ``i``'s fix minus truth (m): its noise, plus the glitch for receiver 1."""
        return self.noise[i - 1] + (self.glitch_m() if i == 1 else 0.0)

    def _selected_error(self, src: int) -> np.ndarray:
        if src == 3:
            return 0.5 * (self.receiver_error(1) + self.receiver_error(2))
        return self.receiver_error(src)

    # ------------------------------------------------------------------ time
    def advance(self, t: float) -> None:
        """Run the receivers, the estimator and the controller up to simulated time ``t``."""
        while self._next_fix <= t:
            self._settle(self._next_fix)
            self._fix(self._next_fix)
            self._next_fix += 1.0 / self.o.rate_hz
        self._settle(t)

    def _settle(self, t: float) -> None:
        dt = t - self.t
        if dt > 0:
            self.c += (self.e - self.c) * (1.0 - math.exp(-dt / self.o.settle_tau))
            self.t = t

    def _fix(self, t: float) -> None:
        o = self.o
        self.noise = self._rng.normal(0.0, 1.0, (2, 3)) * (o.noise * np.array([1.0, 1.0, 1.5]))
        src = self.source()
        z = self._selected_error(src)
        if src != self.selected:             # EKF3: a change of GPS resets the position to it
            self.selected, self.e, self.rejected_since = src, z.copy(), None
            self.resets += 1
        nu = z - self.e
        self.ratio = float(math.hypot(nu[0], nu[1]) / max(o.gate * o.pos_noise, 1e-9))
        if self.ratio <= 1.0:
            self.rejected_since = None
            self.e += nu * (1.0 - math.exp(-(1.0 / o.rate_hz) / max(o.ekf_tau, 1e-9)))
            return
        if self.rejected_since is None:
            self.rejected_since = t
        # the EKF gives up and resets to GPS (1e-9: fix times are sums of 1 / rate_hz)
        if t - self.rejected_since >= o.reject_timeout - 1e-9:
            self.e, self.rejected_since = z.copy(), None
            self.resets += 1

    # ------------------------------------------------------------------ positions
    def truth(self, ref: tuple[float, float, float]) -> np.ndarray:
        """True ENU position for the controller's reference ``ref``."""
        return np.asarray(ref, dtype=float) - self.c

    def estimate(self, ref: tuple[float, float, float]) -> np.ndarray:
        """The estimated ENU position (what GLOBAL_POSITION_INT reports)."""
        return np.asarray(ref, dtype=float) + self.e - self.c

    def receiver(self, i: int, ref: tuple[float, float, float]) -> np.ndarray:
        """Receiver ``i``'s ENU fix."""
        return self.truth(ref) + self.receiver_error(i)
