"""The MAVLink vocabulary the vehicle and the ground station share (pymavlink only).

One definition of each thing both sides of a Shoal link must spell the same way, as MAVSDK's
client and server plugins share one item type:

:mod:`common.mavlink.mission_item`
    :class:`~common.mavlink.mission_item.MissionItem` (the fields of MISSION_ITEM_INT), the frames
    and what their x/y mean, and the exact conversions between degrees (metres) and the integers
    MISSION_ITEM_INT carries.
:mod:`common.mavlink.modes`
    ArduSub's and PX4's ``custom_mode`` numbers and their HEARTBEAT encodings.
:mod:`common.mavlink.signing`
    The MAVLink 2 signing key of a passphrase (MAVProxy's derivation) and of a passphrase file.
:mod:`common.mavlink.params`
    How a parameter value travels in PARAM_VALUE / PARAM_SET's float (C-cast or bytewise).

What each side does with them (the mission server's checks, the file formats, the modes a Shoal
vehicle flies) stays with that side. Nothing here imports ``vehicle``, ``gcs`` or any other Shoal
package.
"""
