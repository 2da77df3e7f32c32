"""One vehicle's end of a ground-station connection: what the protocol modules talk through.

:class:`Channel` sends to one vehicle, subscribes to what it sends, and reads its
:class:`~gcs.vehicle_info.VehicleInfo`; it needs of the connection only the :class:`Station`
protocol (which :class:`gcs.connection.GroundStation` implements), so the protocols never import
the connection.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from gcs.retry import Inbox
from gcs.vehicle_info import VehicleInfo

Build = Callable[[Any], None]  # build(mav): send one message through a pymavlink MAVLink object
Match = Callable[[Any], bool]


class Station(Protocol):
    """What a :class:`Channel` needs of the ground station."""

    source_system: int

    def info(self, sysid: int) -> VehicleInfo: ...

    def subscribe(self, match: Match) -> contextlib.AbstractContextManager[Inbox]: ...

    def send_to(self, sysid: int, build: Build) -> None: ...

    def wait_for(self, predicate: Callable[[dict[int, VehicleInfo]], bool], timeout: float) -> bool: ...


class Channel:
    """Vehicle ``sysid`` as seen through ``station``."""

    def __init__(self, station: Station, sysid: int) -> None:
        self.station = station
        self.sysid = sysid

    @property
    def info(self) -> VehicleInfo:
        """A copy of what is known of the vehicle now."""
        return self.station.info(self.sysid)

    @property
    def compid(self) -> int:
        """The component that sends the vehicle's HEARTBEAT (the autopilot)."""
        return self.info.compid

    def send(self, build: Build) -> None:
        self.station.send_to(self.sysid, build)

    @contextlib.contextmanager
    def subscribe(self, match: Match) -> Iterator[Inbox]:
        """The messages ``match`` selects, while the ``with`` block runs."""
        with self.station.subscribe(match) as inbox:
            yield inbox

    def from_vehicle(self, msg: Any) -> bool:
        """Whether ``msg`` came from this vehicle and is for us (target 0 counts: a broadcast)."""
        if msg.get_srcSystem() != self.sysid:
            return False
        return getattr(msg, "target_system", 0) in (0, self.station.source_system)

    def statustext_or(self, match: Match) -> Match:
        """``match``, widened to this vehicle's STATUSTEXTs (an exchange's explanations)."""
        def wide(msg: Any) -> bool:
            if msg.get_type() == "STATUSTEXT":
                return bool(msg.get_srcSystem() == self.sysid)
            return match(msg)
        return wide

    def request_message(self, msgid: int, compid: int | None = None) -> None:
        """REQUEST_MESSAGE(``msgid``) to the vehicle, unacknowledged (its answer is the message)."""
        target = self.compid if compid is None else compid
        self.send(lambda mav: mav.command_long_send(self.sysid, target, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                    msgid, 0, 0, 0, 0, 0, 0))
