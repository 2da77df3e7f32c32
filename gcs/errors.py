"""What the ground station cannot do: one exception class per failure a caller tells apart.

Every ``str()`` is one line that names the vehicle and says why (the CLI prints it as it is).
"""

from __future__ import annotations

from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink


class GcsError(Exception):
    """Anything the ground station cannot do; ``str()`` is one line."""


class EndpointError(GcsError):
    """A connection string that is not an endpoint, or one that cannot be opened."""


class VehicleUnreachable(GcsError):  # noqa: N818  (the API's name)
    """Vehicles that were not heard, or stopped answering. ``sysids``: which."""

    def __init__(self, sysids: Iterable[int], detail: str = "", *, text: str | None = None) -> None:
        self.sysids = sorted(sysids)
        ids = ", ".join(str(s) for s in self.sysids)
        what = f"vehicle{'s' if len(self.sysids) != 1 else ''} {ids} unreachable" if ids else "no vehicle"
        super().__init__(text if text is not None else f"{what}{': ' + detail if detail else ''}")


class SigningMismatch(VehicleUnreachable):
    """Vehicles heard only in heartbeats whose MAVLink 2 signature did not verify with our key."""

    def __init__(self, sysids: Iterable[int]) -> None:
        ids = sorted(sysids)
        plural = "s" if len(ids) != 1 else ""
        super().__init__(ids, text=f"vehicle{plural} {', '.join(str(s) for s in ids)}: heartbeats arrive but "
                                   "their signatures do not match the key")


class NoReply(VehicleUnreachable):
    """A vehicle that was heard did not answer a request after every retry."""


class CommandRefused(GcsError):  # noqa: N818
    """COMMAND_ACK with a result other than ACCEPTED."""

    def __init__(self, sysid: int, command: int, result: int, statustext: str | None = None) -> None:
        self.sysid, self.command, self.result = sysid, command, result
        self.result_name = enum_name("MAV_RESULT", result)
        self.statustext = statustext
        why = f" ({statustext})" if statustext else ""
        super().__init__(f"vehicle {sysid} refused {enum_name('MAV_CMD', command)}: {self.result_name}{why}")


class MissionRefused(GcsError):  # noqa: N818
    """MISSION_ACK with a MAV_MISSION_RESULT other than ACCEPTED."""

    def __init__(self, sysid: int, what: str, result: int, statustext: str | None = None) -> None:
        self.sysid, self.result = sysid, result
        self.result_name = enum_name("MAV_MISSION_RESULT", result)
        self.statustext = statustext
        why = f" ({statustext})" if statustext else ""
        super().__init__(f"vehicle {sysid} refused the mission {what}: {self.result_name}{why}")


class ModeNotReached(GcsError):  # noqa: N818
    """DO_SET_MODE accepted, but the vehicle's HEARTBEAT then shows another mode (or none came)."""


class ParamError(GcsError):
    """A parameter the vehicle does not have, or a value it did not take."""


def enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def short_name(enum: str, value: int, prefix: str) -> str:
    name = enum_name(enum, value)
    return name[len(prefix):] if name.startswith(prefix) else name
