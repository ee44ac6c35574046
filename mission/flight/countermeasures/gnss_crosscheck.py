"""``--countermeasure gnss-crosscheck``: a GNSS spoofing / glitch detector with a measured detection.

Defend (the stage's countermeasure output on, :mod:`~mission.flight.countermeasures.base`) =
compare the primary receiver with an independent position source:

- **receivers** (ArduPilot, the default where GPS2_RAW arrives): the horizontal distance between
  GPS_RAW_INT (receiver 1, ArduPilot's GPS instance 0) and GPS2_RAW (instance 1) fixes less
  than 0.5 s apart (both stamped with the vehicle's boot time, ``last_fix_time_ms``);
- **ekf** (PX4, or no second receiver): the EKF's horizontal position innovation test ratio,
  EKF_STATUS_REPORT ``pos_horiz_variance`` (ArduPilot) or ESTIMATOR_STATUS ``pos_horiz_ratio``
  (PX4); above 1 the EKF is rejecting the receiver.

Detection = the disagreement stays over ``threshold`` for ``dwell`` vehicle seconds within one
stage (the dwell restarts when a stage starts or the output goes off): ``DETECTED seq=n`` of the
stage being flown, then the mitigation, then the attack is disabled (``--physical-attack
gps-glitch`` clears the glitch on the DETECTED event). Defaults, justified by receiver noise:

- ``threshold`` 5 m: two receivers with 0.3 m noise per axis (the embedded vehicle's; SITL's
  are noiseless) disagree by a Rayleigh distance of sigma 0.42 m, so 5 m is ~12 sigma (P of one
  false sample ~ exp(-70)); it stays under ArduPilot's own consistency limits (the EKF's 5-sigma
  innovation gate of 2.5 m on a 0.5 m receiver is stricter, EK3_GLITCH_RAD 25 m looser); for
  real receivers with a CEP of ~2.5 m use >= 3 sqrt(2) sigma ~ 10 m;
- ``dwell`` 1.0 s: ArduCopter's EKF failsafe (``ekf_check.cpp``: EKF_CHECK_ITERATIONS_MAX = 10
  checks at 10 Hz, "1 second of bad variances signals a failure") and five fixes of a 5 Hz
  receiver (SIM_GPS1_HZ): no single outlier fix detects;
- ``ratio`` 1.0 for the EKF source: the innovation gate itself (ArduPilot's GCS colours the
  variances amber from 0.5 and red from 0.8, FS_EKF_THRESH 0.8; 1.0 means the fix is rejected).

Mitigation (ArduPilot) = the healthy source: ``GPS_AUTO_SWITCH`` 0 ("use primary", so the
selection stays manual) and ``GPS_PRIMARY`` 1 (receiver 2), as ArduPilot's ``gps_switch.lua``
example switches receivers; EKF3 resets its position to the new receiver. When the next edge
starts (a new edge-game) the original source is selected again. PX4 has no run-time receiver
selection: the detection is reported, the mitigation is recorded as unavailable.

The second receiver (ArduPilot, :meth:`GnssCrosscheck.configure`, before any stream is asked
for): ArduPilot finds its GNSS receivers at boot (SITL: ``SIM_GPS2_ENABLE`` / ``GPS2_TYPE`` set
live and no reboot, and arming is refused for as long as one retries, "GPS 2: was not found";
field notes). So when ``SIM_GPS2_ENABLE`` or ``GPS2_TYPE`` is 0 (set to 1 here), or both are set
but no GPS2_RAW answers a ``MAV_CMD_REQUEST_MESSAGE`` (set live, never rebooted), the autopilot
must reboot: the sortie says so in one line (``REBOOT``), reboots it
(:func:`mission.link.reboot.reboot`: ACK, quiet, back, ready; a TCP link reconnected) and asks
for every stream on the link that comes back (rates are volatile); only when it needs one: a
vehicle with the receiver at boot is not rebooted. With ``--no-reboot`` (``reboot=False``) it
refuses in one line before anything on the vehicle is changed. Without GPS2_RAW after the reboot
the sortie stops before the upload with a one-line error saying so.

Parameters changed for the sortie (``SIM_GPS2_ENABLE`` / ``GPS2_TYPE`` set to 1 when 0, the
two selection parameters) and the stream rates asked for (GPS_RAW_INT, GPS2_RAW,
EKF_STATUS_REPORT / ESTIMATOR_STATUS, and SIMSTATE, SITL's true position, for the record) are
put back by :meth:`restore` at the end, also on errors and Ctrl-C. The receiver needs no second
reboot to go: ``GPS2_TYPE`` 0 switches the instance off at once (``AP_GPS::update_instance``: an
instance of type 0 is NO_GPS) and ``SIM_GPS2_ENABLE`` 0 stops SITL's simulated receiver; both
are stored, so the next boot is as before the sortie (an operator's choice: leave no changed
configuration behind, and do not reboot a vehicle that just landed).

References
----------
ArduPilot GPS blending / dual GPS (GPS2_TYPE, GPS_AUTO_SWITCH 1 UseBest, 2 Blend; ardupilot.org
common-gps-blending), AP_Scripting ``examples/gps_switch.lua`` (GPS_AUTO_SWITCH 0, GPS_PRIMARY
0/1), ArduCopter ``ekf_check.cpp`` (1 s of bad variances), AP_NavEKF3 (EK3_POS_I_GATE,
EK3_POSNE_M_NSE, gpsRetryTimeNoTAS_ms = 7000), AP_GPS ``send_mavlink_gps_raw`` (instance 0,
boot-time stamps); MAVLink GPS2_RAW (124), EKF_STATUS_REPORT (193), ESTIMATOR_STATUS (230),
SIMSTATE (164). Banik & Bopardikar, Eq. V_k - lvl1 (the stopping state).
"""

from __future__ import annotations

import math
from typing import Any

from planner.errors import LinkError, MissionError

from mission.flight.countermeasures.base import Countermeasure

__all__ = ["GnssCrosscheck", "DEFAULT_THRESHOLD", "DEFAULT_DWELL", "DEFAULT_RATIO"]

DEFAULT_THRESHOLD, DEFAULT_DWELL, DEFAULT_RATIO = 5.0, 1.0, 1.0
_DEG = math.pi / 180.0 * 6378137.0
_ARDUPILOT, _PAIR = 3, 0.5


class GnssCrosscheck(Countermeasure):
    """Receiver cross-check with a dwell (module docstring).

    Parameters
    ----------
    threshold : metres (receivers) of disagreement; ``ratio`` the EKF test ratio (ekf source)
    dwell : vehicle seconds the disagreement must last
    rate_hz : the rate asked for the GNSS and EKF messages (simulated time on SITL)
    """

    name = "gnss-crosscheck"
    booked = False
    physical_attack = "gps-glitch"
    types = frozenset({"GPS_RAW_INT", "GPS2_RAW", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS",
                       "SIMSTATE"})

    def __init__(self, threshold: float = DEFAULT_THRESHOLD, dwell: float = DEFAULT_DWELL,
                 ratio: float = DEFAULT_RATIO, rate_hz: float = 10.0):
        super().__init__()
        for what, v in (("threshold", threshold), ("dwell", dwell), ("ratio", ratio),
                        ("rate_hz", rate_hz)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise MissionError(f"gnss-crosscheck {what}: must be a number > 0, got {v!r}")
        self.threshold, self.dwell, self.ratio = float(threshold), float(dwell), float(ratio)
        self.rate_hz = float(rate_hz)
        self.source = "receivers"
        self.fix: dict[int, tuple | None] = {1: None, 2: None}
        self.since: float | None = None
        self.samples: list[tuple[float, float]] = []     # (flight t, disagreement)
        self.detections: list[dict] = []
        self.mitigated: int | None = None                # the path edge mitigated on
        self.streams: Any = None
        self.truth_streams: Any = None
        self._stage: Any = None
        self._ardupilot = True
        self._configured = False
        self.rebooted = False            # configure() asked for a reboot

    def vehicle_options(self, seed: int | None) -> dict:
        """The embedded vehicle with two receivers and no booked detection."""
        return {"gnss": {"seed": int(seed or 0)}, "booked_detection": False}

    # ------------------------------------------------------------------ set-up
    def configure(self, link: Any, *, reboot: bool = True) -> str | None:
        """ArduPilot: the second receiver on. Returns why the autopilot must reboot for it (one
        line; the caller reboots), None when it needs none (PX4, or the receiver found at boot).

        Raises
        ------
        MissionError
            A reboot is needed and ``reboot`` is False (``--no-reboot``): nothing was changed.
        LinkError
            A parameter could not be set (what was set is put back by :meth:`restore`).
        """
        from mission.link.param import read_param
        from planner.errors import CommandError

        self._configured = True
        self._ardupilot = int(getattr(link, "autopilot", _ARDUPILOT)) == _ARDUPILOT
        if not self._ardupilot:
            return None
        values: dict[str, float] = {}
        for name in ("SIM_GPS2_ENABLE", "GPS2_TYPE"):
            try:
                values[name] = read_param(link, name, timeout=0.5, retries=1).value
            except CommandError:
                continue                # a real vehicle has no SIM_ parameters
        off = [n for n, v in values.items() if v == 0]
        if off:
            what = " and ".join(f"{n} 1" for n in off)
            why = f"{what}: the autopilot reboots for the second receiver"
            need = f"needs {what} and a reboot"
        elif "GPS2_TYPE" in values and not self._gps2_heard(link):
            what = f"GPS2_TYPE {values['GPS2_TYPE']:g} set but no GPS2_RAW"
            why = f"{what}: the autopilot reboots to find the second receiver"
            need = f"is not there ({what}: set since the last boot) and needs a reboot"
        else:
            return None
        if not reboot:
            raise MissionError(f"gnss-crosscheck: the second receiver {need} of the autopilot "
                               "(ArduPilot detects GNSS receivers at boot), which --no-reboot "
                               "forbids; nothing changed: enable it and reboot before the sortie, "
                               "or fly without --no-reboot")
        for name in off:
            if not self.set_param(link, name, 1.0):
                raise LinkError(f"gnss-crosscheck: {name} 1 not set ({self.changes[-1].message})")
        self.rebooted = True
        return f"{why} (ArduPilot detects receivers at boot)"

    @staticmethod
    def _gps2_heard(link: Any) -> bool:
        """GPS2_RAW answers MAV_CMD_REQUEST_MESSAGE (ArduPilot acks and sends nothing without a
        second receiver); two tries."""
        from mission.link.command import request_message
        from planner.errors import CommandError

        with link.subscribe({"GPS2_RAW"}) as sub:
            for _ in range(2):
                try:
                    request_message(link, 124, timeout=0.5, retries=1)
                except CommandError:
                    return False
                if sub.get(0.5) is not None:
                    return True
        return False

    def prepare(self, link: Any) -> list[tuple[str, str]]:
        """The GNSS / EKF / truth streams asked for and checked (after :meth:`configure`)."""
        from mission.link.streams import StreamSpec, request_streams

        if not self._configured:        # a caller that cannot reboot: set it live, as before
            self.configure(link)
        r = self.rate_hz
        specs = [StreamSpec(24, r, True, "receiver 1 (the cross-check)"),
                 StreamSpec(124, r, self._ardupilot, "receiver 2 (the cross-check)"),
                 StreamSpec(193 if self._ardupilot else 230, r, not self._ardupilot,
                            "the EKF innovations")]
        try:
            self.streams = request_streams(link, specs, arrival_timeout=3.0)
        except LinkError as exc:
            self.restore(link)
            hint = ("the autopilot was rebooted for it and reports no second receiver (SITL: "
                    "SIM_GPS2_ENABLE 1, GPS2_TYPE 1; a vehicle: a receiver connected)"
                    if self.rebooted else "on ArduPilot SITL a second receiver needs "
                    "SIM_GPS2_ENABLE 1, GPS2_TYPE 1 and a reboot")
            raise LinkError(f"gnss-crosscheck: {exc}; {hint}") from None
        # SITL's true position, for the record only: asked for, never waited for (a real
        # vehicle has none, and waiting would cost every sortie the arrival timeout)
        self.truth_streams = request_streams(
            link, [StreamSpec(164, r, False, "the true position (SITL) for the record")],
            arrival_timeout=0.0)
        self.source = "receivers" if self.streams.arrived(124) else "ekf"
        what = (f"GPS_RAW_INT vs GPS2_RAW over {self.threshold:g} m" if self.source == "receivers"
                else f"EKF position test ratio over {self.ratio:g}")
        return [("COUNTERMEASURE", f"gnss-crosscheck: {what} for {self.dwell:g} s detects; "
                 "parameters and stream rates restored at the end"
                 + (" (GPS2_TYPE 0 switches receiver 2 off at once: no second reboot)"
                    if self.rebooted else ""))]

    def restore(self, link: Any) -> list[str]:
        """Parameters (base class), then the stream rates asked for."""
        done = self._restored
        bad = super().restore(link)
        if not done and link is not None:
            for streams in (self.streams, self.truth_streams):
                if streams is not None:
                    streams.restore(link)
        return bad

    # ------------------------------------------------------------------ detector
    def feed(self, msg: Any, host: Any) -> list[tuple[str, int]]:
        """One GNSS / EKF / SIMSTATE message; a completed dwell gives ``("DETECTED", seq)``."""
        t = msg.get_type()
        if t == "SIMSTATE":
            self.truth.append((host.now(), msg.lat / 1e7, msg.lng / 1e7))
            return []
        self._stage_check(host)
        if t in ("GPS_RAW_INT", "GPS2_RAW"):
            i = 1 if t == "GPS_RAW_INT" else 2
            self.fix[i] = ((msg.time_usec / 1e6, msg.lat / 1e7, msg.lon / 1e7)
                           if int(msg.fix_type) >= 3 else None)
            a, b = self.fix[1], self.fix[2]
            if self.source != "receivers" or a is None or b is None or abs(a[0] - b[0]) > _PAIR:
                return []
            k = math.cos(math.radians(a[1])) * _DEG
            value = math.hypot((a[1] - b[1]) * _DEG, (a[2] - b[2]) * k)
            over, tv = value > self.threshold, max(a[0], b[0])
        elif t in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
            if self.source != "ekf":
                return []
            value = float(msg.pos_horiz_variance if t == "EKF_STATUS_REPORT" else msg.pos_horiz_ratio)
            tv = (msg.time_usec / 1e6 if t == "ESTIMATOR_STATUS" else float(host.pos[3]))
            over = value > self.ratio
        else:
            return []
        self.samples.append((host.now(), value))
        return self._dwell(over, tv, value, host)

    def _dwell(self, over: bool, tv: float, value: float, host: Any) -> list[tuple[str, int]]:
        idx = host.open_idx
        if not over or idx is None or host.cm_on is not True or host.stopped[host.keys[idx][0]]:
            self.since = None
            return []
        if self.since is None or not math.isfinite(tv):
            self.since = tv
            return []
        if tv - self.since < self.dwell:
            return []
        seq = int(host.seq_of[idx])
        with self._lock:
            if seq in self._detected:
                return []
            self._detected.add(seq)
        self.detections.append({"seq": seq, "t": host.now(), "vehicle_time": tv,
                                "since": self.since, "value": value, "source": self.source})
        self.since = None
        self.mitigate(seq, host)
        return [("DETECTED", seq)]

    def _stage_check(self, host: Any) -> None:
        idx = host.open_idx
        if idx == self._stage:
            return
        self._stage, self.since = idx, None
        if self.mitigated is not None and idx is not None and host.keys[idx][0] != self.mitigated:
            self._select_original(host, idx)

    # ------------------------------------------------------------------ mitigation
    def mitigate(self, seq: int, host: Any) -> None:
        """Switch the autopilot to receiver 2 (GPS_AUTO_SWITCH 0, GPS_PRIMARY 1)."""
        idx = host.open_idx
        if not self._ardupilot:
            host.event("MITIGATION_UNAVAILABLE", "PX4 has no run-time GNSS receiver selection",
                       seq, idx)
            return
        ok = self.set_param(host.link, "GPS_AUTO_SWITCH", 0.0)
        ok = self.set_param(host.link, "GPS_PRIMARY", 1.0) and ok
        self.mitigated = host.keys[idx][0] if idx is not None else None
        host.event("MITIGATED" if ok else "MITIGATION_FAILED",
                   "GPS_AUTO_SWITCH=0, GPS_PRIMARY=1: the autopilot uses receiver 2"
                   + ("" if ok else f" ({self.changes[-1].message})"), seq, idx)

    def _select_original(self, host: Any, idx: int) -> None:
        """A new edge (a new edge-game): the original receiver selection again."""
        self.mitigated = None
        for name in ("GPS_PRIMARY", "GPS_AUTO_SWITCH"):
            if name in self._original:
                self.set_param(host.link, name, self._original[name])
        host.event("SOURCE_RESTORED", "GPS_PRIMARY / GPS_AUTO_SWITCH back to "
                   f"{self._original.get('GPS_PRIMARY', 0):g} / "
                   f"{self._original.get('GPS_AUTO_SWITCH', 1):g}", None, idx)
