"""ArduPilot's ``REQUEST_DATA_STREAM`` groups: which messages each ``MAV_DATA_STREAM`` turns on.

The one table both sides use: a ground station falling back to ``REQUEST_DATA_STREAM`` when
``MAV_CMD_SET_MESSAGE_INTERVAL`` is refused (:data:`mission.link.streams.DATA_STREAM_OF`, message
-> groups) and the embedded vehicle answering it (:data:`mission.vehicle.streams.DATA_STREAMS`,
group -> messages); each derives its view from :data:`ARDUPILOT_GROUPS`, with its own
documented differences.

References
----------
ArduPilot ``ArduCopter/GCS_Mavlink.cpp`` (``STREAM_*_msgs``, ``all_stream_entries``); MAVLink
common.xml ``MAV_DATA_STREAM``.
"""

from __future__ import annotations

__all__ = ["ARDUPILOT_GROUPS", "message_groups", "MAV_DATA_STREAM_ALL", "RAW_SENSORS", "EXTENDED_STATUS", "RC_CHANNELS",
           "RAW_CONTROLLER", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3"]

# MAV_DATA_STREAM (common.xml)
MAV_DATA_STREAM_ALL, RAW_SENSORS, EXTENDED_STATUS, RC_CHANNELS, RAW_CONTROLLER = 0, 1, 2, 3, 4
POSITION, EXTRA1, EXTRA2, EXTRA3 = 6, 10, 11, 12

#: MAV_DATA_STREAM id -> the messages of the group that are asked for by group here (ArduCopter's
#: ``STREAM_*_msgs``; RELAY_STATUS is in EXTRA3 from ArduPilot 4.5 on): what this project's
#: ground station asks for, the HUD's ATTITUDE (EXTRA1) and VFR_HUD (EXTRA2) that QGroundControl
#: and MAVProxy ask for, and what the embedded vehicle simulates of the rest: GPS2_RAW (sent
#: only while a second receiver exists, as ``AP_GPS::send_mavlink_gps2_raw``), SITL's SIMSTATE
#: (EXTRA1) and EKF_STATUS_REPORT (EXTRA3). RAW_SENSORS and RAW_CONTROLLER hold nothing
#: simulated; EXTENDED_SYS_STATE is in no group.
ARDUPILOT_GROUPS: dict[int, tuple[int, ...]] = {
    RAW_SENSORS: (),
    EXTENDED_STATUS: (1, 42, 24, 124),     # SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, GPS2_RAW
    RC_CHANNELS: (36,),                    # SERVO_OUTPUT_RAW
    RAW_CONTROLLER: (),
    POSITION: (33,),                       # GLOBAL_POSITION_INT
    EXTRA1: (30, 164),                     # ATTITUDE, SIMSTATE
    EXTRA2: (74,),                         # VFR_HUD
    EXTRA3: (193, 376),                    # EKF_STATUS_REPORT, RELAY_STATUS
}


def message_groups(*tables: dict[int, tuple[int, ...]]) -> dict[int, tuple[int, ...]]:
    """Message id -> the groups holding it (ascending) in any of ``tables`` (group -> messages)."""
    out: dict[int, set[int]] = {}
    for table in tables:
        for group, msgs in table.items():
            for msg_id in msgs:
                out.setdefault(msg_id, set()).add(group)
    return {msg_id: tuple(sorted(groups)) for msg_id, groups in out.items()}
