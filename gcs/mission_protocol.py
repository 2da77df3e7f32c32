"""The mission protocol of one vehicle, the client side (MAVLink developer guide, "Mission Protocol").

Upload
    MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT ... -> MISSION_ACK. A float
    MISSION_REQUEST (an older vehicle) is answered with a float MISSION_ITEM. The items are
    renumbered 0..n-1 with exactly one ``current`` (:func:`gcs.mission_files.renumber`).
Download
    MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT (or a float
    MISSION_ITEM) ... -> our MISSION_ACK.
Clear
    MISSION_CLEAR_ALL -> MISSION_ACK.

The last message is resent after ``timeout`` s (1.5, the spec's default, while waiting for the
first reply) or ``item_timeout`` s (0.25, per item), ``retries`` times (5); a MISSION_ACK with an
error raises :class:`~gcs.errors.MissionRefused` with the MAV_MISSION_RESULT's name and the
vehicle's STATUSTEXT. The items are :class:`common.mavlink.mission_item.MissionItem`, the type the
vehicle's mission server stores.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem
from gcs.channel import Build, Channel, Match
from gcs.errors import GcsError, MissionRefused, NoReply
from gcs.mission_files import home_item, renumber
from gcs.retry import Done, Inbox, Progress, RetriesExhausted, Step, exchange, explanation

Progressed = Callable[[int, int], None]  # progress(done, total)

MISSION_TIMEOUT = 1.5  # s, the spec's default: waiting for MISSION_COUNT / the first request / an ACK
MISSION_ITEM_TIMEOUT = 0.25  # s, the spec's per-item timeout
MISSION_RETRIES = 5  # the spec's default
HOME_TIMEOUT = 1.0  # s to wait for a HOME_POSITION asked for
_UPLOAD_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
_DOWNLOAD_REPLIES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK")


class Missions:
    """The mission (and any other ``mission_type``) of the vehicle behind ``channel``.

    Attributes
    ----------
    timeout, item_timeout : float
        s before the last message is resent: waiting for the first reply, and per item.
    retries : int
        Resends without progress before :class:`~gcs.errors.NoReply`.
    """

    def __init__(self, channel: Channel) -> None:
        self.channel = channel
        self.timeout = MISSION_TIMEOUT
        self.item_timeout = MISSION_ITEM_TIMEOUT
        self.retries = MISSION_RETRIES

    def _match(self, mission_type: int, kinds: tuple[str, ...]) -> Match:
        ch = self.channel

        def match(msg: Any) -> bool:
            return (msg.get_type() in kinds and ch.from_vehicle(msg)
                    and getattr(msg, "mission_type", 0) == mission_type)
        return ch.statustext_or(match)

    def upload(self, items: list[MissionItem], progress: Progressed | None = None,
               mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """Upload ``items`` (renumbered 0..n-1, exactly one current); raises MissionRefused or NoReply."""
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        items = renumber(replace(it, mission_type=mission_type) for it in items)
        n = len(items)
        texts: list[str] = []

        def send_count(mav: Any) -> None:
            mav.mission_count_send(sysid, compid, n, mission_type)

        last: list[Build] = [send_count]  # what a timeout resends: the count, then the last item
        done = [0]  # items sent so far (the highest seq requested + 1)
        with ch.subscribe(self._match(mission_type, _UPLOAD_REPLIES)) as inbox:
            def reply(msg: Any) -> Step:
                kind = msg.get_type()
                if kind == "MISSION_ACK":
                    if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionRefused(sysid, "upload", msg.type, explanation(inbox, texts))
                    if progress is not None:
                        progress(n, n)
                    return Done()
                if not 0 <= msg.seq < n:
                    return None
                it = items[msg.seq]
                as_float = kind == "MISSION_REQUEST"  # an older vehicle: answered in kind
                last[0] = _float_item(sysid, compid, it) if as_float else _int_item(sysid, compid, it)
                ch.send(last[0])
                done[0] = max(done[0], msg.seq + 1)
                if progress is not None:
                    progress(msg.seq, n)
                return Progress(self.item_timeout)

            try:
                exchange(inbox, lambda _attempt: ch.send(last[0]), reply, timeout=self.timeout,
                         retries=self.retries, texts=texts)
            except RetriesExhausted as e:
                what = "MISSION_REQUEST" if done[0] == 0 else f"a request after item {done[0] - 1}"
                raise NoReply([sysid], f"no {what} for the mission upload after {e.tries} tries") from None

    def download(self, progress: Progressed | None = None,
                 mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        """The vehicle's mission; raises MissionRefused, NoReply, or GcsError for an item no
        MISSION_ITEM_INT can hold."""
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        texts: list[str] = []
        with ch.subscribe(self._match(mission_type, _DOWNLOAD_REPLIES)) as inbox:
            def request_list(mav: Any) -> None:
                mav.mission_request_list_send(sysid, compid, mission_type)

            count = self._reply(inbox, request_list, ("MISSION_COUNT",), None, self.timeout, texts,
                                "download").count
            items: list[MissionItem] = []
            for seq in range(count):
                def request(mav: Any, seq: int = seq) -> None:
                    mav.mission_request_int_send(sysid, compid, seq, mission_type)

                msg = self._reply(inbox, request, ("MISSION_ITEM_INT", "MISSION_ITEM"), seq,
                                  self.item_timeout, texts, "download")
                try:
                    items.append(MissionItem.from_message(msg))
                except ValueError as e:
                    raise GcsError(f"vehicle {sysid} sent mission item {seq} that no MISSION_ITEM_INT "
                                   f"holds: {e}") from None
                if progress is not None:
                    progress(seq + 1, count)
            if count:
                ch.send(lambda mav: mav.mission_ack_send(sysid, compid, mavlink.MAV_MISSION_ACCEPTED,
                                                         mission_type))
            if progress is not None and not count:
                progress(0, 0)
        return items

    def clear(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """MISSION_CLEAR_ALL; raises MissionRefused or NoReply."""
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        texts: list[str] = []
        with ch.subscribe(self._match(mission_type, ("MISSION_ACK",))) as inbox:
            def clear(mav: Any) -> None:
                mav.mission_clear_all_send(sysid, compid, mission_type)

            ack = self._reply(inbox, clear, ("MISSION_ACK",), None, self.timeout, texts, "clear")
            if ack.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRefused(sysid, "clear", ack.type, explanation(inbox, texts))

    def home(self, timeout: float = HOME_TIMEOUT) -> MissionItem | None:
        """The vehicle's home position as a seq-0 item (asked for with REQUEST_MESSAGE when not yet
        heard), or None if it reports none."""
        ch = self.channel
        info = ch.info
        if info.home is None:
            with ch.subscribe(lambda m: m.get_type() == "HOME_POSITION" and m.get_srcSystem()
                              == ch.sysid) as inbox:
                ch.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, info.compid)
                inbox.get(timeout)
            info = ch.info
        return None if info.home is None else home_item(*info.home)

    def _reply(self, inbox: Inbox, build: Build, kinds: tuple[str, ...], seq: int | None, timeout: float,
               texts: list[str], what: str) -> Any:
        """Send ``build`` and wait for a reply of ``kinds`` (with ``seq``), resending on timeouts; an
        error MISSION_ACK meanwhile raises MissionRefused."""
        ch = self.channel

        def reply(msg: Any) -> Step:
            kind = msg.get_type()
            if kind == "MISSION_ACK" and "MISSION_ACK" not in kinds:
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise MissionRefused(ch.sysid, what, msg.type, explanation(inbox, texts))
                return None
            if kind in kinds and (seq is None or msg.seq == seq):
                return Done(msg)
            return None

        try:
            return exchange(inbox, lambda _attempt: ch.send(build), reply, timeout=timeout,
                            retries=self.retries, texts=texts)
        except RetriesExhausted as e:
            awaited = "/".join(kinds) + ("" if seq is None else f" {seq}")
            raise NoReply([ch.sysid], f"no {awaited} for the mission {what} after {e.tries} tries, "
                                      f"{timeout:g} s each") from None


def _int_item(sysid: int, compid: int, it: MissionItem) -> Build:
    msg = it.to_message(sysid, compid)
    return lambda mav: mav.send(msg)


def _float_item(sysid: int, compid: int, it: MissionItem) -> Build:
    msg = it.to_float_message(sysid, compid)
    return lambda mav: mav.send(msg)
