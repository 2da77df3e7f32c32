"""One vehicle of a ground station: its commands, mission and parameters in one handle.

:class:`VehicleHandle` holds the three protocol "plugins" (as MAVSDK's ``System`` holds
``action``, ``mission`` and ``param``) over one :class:`~gcs.channel.Channel`, and offers their
operations under the names the CLI and the fleet launcher use.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem
from gcs.channel import Channel, Station
from gcs.command_protocol import MODE_CONFIRM, Commands
from gcs.mission_protocol import HOME_TIMEOUT, Missions, Progressed
from gcs.param_protocol import Params
from gcs.vehicle_info import VehicleInfo


class VehicleHandle:
    """Vehicle ``sysid`` of ``station`` (heard already).

    Attributes
    ----------
    action : Commands
        COMMAND_LONG/INT and the actions on it (arm, modes, mission start, go to, return).
    mission : Missions
        Upload, download and clear; the home position.
    param : Params
        List, read and write parameters.
    """

    def __init__(self, station: Station, sysid: int) -> None:
        self.sysid = sysid
        self.channel = Channel(station, sysid)
        self.action = Commands(self.channel)
        self.mission = Missions(self.channel)
        self.param = Params(self.channel)

    @property
    def info(self) -> VehicleInfo:
        return self.channel.info

    @property
    def compid(self) -> int:
        return self.channel.compid

    # ---- commands ---------------------------------------------------------------------------------------

    def command(self, command: int, *params: float, use_int: bool = False, timeout: float | None = None,
                retries: int | None = None, frame: int = mavlink.MAV_FRAME_GLOBAL_INT) -> None:
        """See :meth:`gcs.command_protocol.Commands.command`."""
        self.action.command(command, *params, use_int=use_int, timeout=timeout, retries=retries, frame=frame)

    def arm(self) -> None:
        self.action.arm()

    def disarm(self) -> None:
        self.action.disarm()

    def set_mode(self, name: str, confirm: float = MODE_CONFIRM) -> str:
        """See :meth:`gcs.command_protocol.Commands.set_mode`."""
        return self.action.set_mode(name, confirm)

    def mission_start(self) -> None:
        self.action.mission_start()

    def goto(self, lat: float, lon: float, depth: float) -> None:
        self.action.goto(lat, lon, depth)

    def rtl(self) -> None:
        self.action.rtl()

    # ---- missions ---------------------------------------------------------------------------------------

    def upload_mission(self, items: list[MissionItem], progress: Progressed | None = None,
                       mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        self.mission.upload(items, progress, mission_type)

    def download_mission(self, progress: Progressed | None = None,
                         mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        return self.mission.download(progress, mission_type)

    def clear_mission(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        self.mission.clear(mission_type)

    def home(self, timeout: float = HOME_TIMEOUT) -> MissionItem | None:
        return self.mission.home(timeout)

    # ---- parameters -------------------------------------------------------------------------------------

    def params(self, progress: Progressed | None = None) -> dict[str, float]:
        return self.param.all(progress)

    def param_get(self, name: str) -> float:
        return self.param.get(name)

    def param_set(self, name: str, value: float) -> float:
        return self.param.set(name, value)
