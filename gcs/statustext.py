"""Whole texts out of STATUSTEXT messages, which MAVLink 2 sends in chunks.

A STATUSTEXT carries 50 characters. A longer text goes as several messages sharing one nonzero
``id``, numbered by ``chunk_seq`` from 0; the last chunk is shorter than 50 characters (empty when
the text is a multiple of 50 long). An ``id`` of 0 is a text in one message. The chunks of one text
are joined in ``chunk_seq`` order, whatever order they arrived in.
"""

from __future__ import annotations

from typing import Any

TEXT_LEN = 50  # characters in one STATUSTEXT


class StatusTextAssembler:
    """Joins chunked STATUSTEXTs per sender; holds at most ``max_pending`` incomplete texts (the
    oldest is dropped: its missing chunk was lost)."""

    def __init__(self, max_pending: int = 16) -> None:
        self.max_pending = max_pending
        self._parts: dict[tuple[int, int], dict[int, str]] = {}  # (sysid, id) -> chunk_seq -> text

    def add(self, msg: Any) -> str | None:
        """The whole text ``msg`` completes, or None while chunks of it are missing."""
        text = str(msg.text)
        ident = int(getattr(msg, "id", 0) or 0)
        if ident == 0:
            return text
        key = (msg.get_srcSystem(), ident)
        parts = self._parts.pop(key, {})  # re-inserted below: the newest last
        parts[int(getattr(msg, "chunk_seq", 0))] = text
        ends = [seq for seq, chunk in parts.items() if len(chunk) < TEXT_LEN]
        if ends and all(seq in parts for seq in range(min(ends))):
            return "".join(parts[seq] for seq in range(min(ends) + 1))
        self._parts[key] = parts
        while len(self._parts) > self.max_pending:
            del self._parts[next(iter(self._parts))]
        return None
