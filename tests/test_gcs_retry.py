"""gcs/retry.py: the one send/wait/resend loop of every ground-station exchange, message by message.

The inbox is scripted: each ``get`` hands the next message, or None where the real subscription
would have timed out; the exchanges over real UDP are tested in the other ``test_gcs_*`` files.
"""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.retry import Done, Extend, Progress, RetriesExhausted, Step, exchange, explanation

TIMEOUT = None  # what the scripted inbox hands where the wait ran out


class Script:
    """An inbox that hands ``messages`` in order (then times out for ever), recording each wait."""

    def __init__(self, *messages: Any) -> None:
        self.messages = list(messages)
        self.waits: list[float] = []

    def get(self, timeout: float) -> Any:
        self.waits.append(timeout)
        return self.messages.pop(0) if self.messages else None


def ack(result: int) -> Any:
    return mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, result)


def text(words: str) -> Any:
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, words.encode())


def command_reply(msg: Any) -> Step:
    if msg.result == mavlink.MAV_RESULT_ACCEPTED:
        return Done("accepted")
    if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
        return Extend(3.0)
    raise ValueError(f"refused {msg.result}")


def run(inbox: Script, reply: Any = command_reply, retries: int = 2) -> tuple[Any, list[int], list[str]]:
    sent: list[int] = []
    texts: list[str] = []
    value = exchange(inbox, sent.append, reply, timeout=1.0, retries=retries, texts=texts)
    return value, sent, texts


def test_an_answer_ends_the_exchange_after_one_send() -> None:
    assert run(Script(ack(mavlink.MAV_RESULT_ACCEPTED))) == ("accepted", [0], [])


def test_each_timeout_resends_with_the_attempt_number() -> None:
    assert run(Script(TIMEOUT, TIMEOUT, ack(mavlink.MAV_RESULT_ACCEPTED)))[:2] == ("accepted", [0, 1, 2])


def test_retries_resends_then_it_gives_up() -> None:
    sent: list[int] = []
    with pytest.raises(RetriesExhausted) as info:
        exchange(Script(), sent.append, command_reply, timeout=0.5, retries=2, texts=[])
    assert sent == [0, 1, 2] and info.value.tries == 3 and info.value.timeout == 0.5


def test_statustexts_are_collected_not_replied_to() -> None:
    inbox = Script(text("busy"), TIMEOUT, text("still busy"), ack(mavlink.MAV_RESULT_ACCEPTED))
    value, sent, texts = run(inbox)
    assert (value, sent, texts) == ("accepted", [0, 1], ["busy", "still busy"])


def test_other_messages_keep_the_wait_going() -> None:
    def only_seq_2(msg: Any) -> Step:
        return Done(msg.seq) if msg.seq == 2 else None

    req = [mavlink.MAVLink_mission_request_int_message(255, 190, s, 0) for s in (0, 1, 2)]
    assert run(Script(*req), only_seq_2) == (2, [0], [])


def test_in_progress_waits_longer_without_resending() -> None:
    inbox = Script(ack(mavlink.MAV_RESULT_IN_PROGRESS), ack(mavlink.MAV_RESULT_ACCEPTED))
    assert run(inbox)[:2] == ("accepted", [0])
    assert inbox.waits[0] <= 1.0 and 1.0 < inbox.waits[1] <= 3.0  # the second wait is the extended one


def test_progress_starts_the_retry_count_again_with_its_timeout() -> None:
    step = mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0)
    done = mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0)

    def upload(msg: Any) -> Step:
        return Done("ok") if msg.get_type() == "MISSION_ACK" else Progress(0.25)

    # Two timeouts, a step, two timeouts again: with retries=2 only a restarted count gets through.
    inbox = Script(TIMEOUT, TIMEOUT, step, TIMEOUT, TIMEOUT, done)
    assert run(inbox, upload) == ("ok", [0, 1, 2, 1, 2], [])
    assert max(inbox.waits[3:]) <= 0.25  # the new timeout


def test_a_refusal_raised_by_reply_ends_the_exchange() -> None:
    with pytest.raises(ValueError, match="refused 4"):
        run(Script(ack(mavlink.MAV_RESULT_FAILED)))


def test_explanation_waits_for_the_first_statustext() -> None:
    assert explanation(Script(ack(0), text("no GPS")), []) == "no GPS"
    assert explanation(Script(text("later")), ["said before"]) == "said before"
    assert explanation(Script(), [], grace=0.01) is None
