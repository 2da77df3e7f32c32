"""The acoustic medium that carries the neighbour-state messages, shared by the simulator's relay
(``sim/server.py``), the lab runner and the vehicle process, so that all of them deliver and lose
exactly the same messages for a seed.

Two media (``[comms] medium``, :class:`common.scenario.CommsMedium`):

* ``ideal`` (the default, the paper's assumption) -- every vehicle's state of step ``k`` reaches
  every other vehicle for its tick ``k + 1``, each message lost with ``loss_probability``.
* ``acoustic`` -- a modem network as at sea:

  - **TDMA.** Vehicle ``i`` (1-based) transmits once a cycle of ``tdma_period`` s, in slot
    ``i - 1`` of length ``tdma_slot`` s: at the first control tick at or after
    ``c * tdma_period + (i - 1) * tdma_slot``, ``c = 0, 1, ...`` (:func:`transmits`). The slots
    never overlap (the scenario checks that ``N`` of them fit in the cycle), so no two vehicles of
    the cycle transmit at once. ``tdma_period = 0`` transmits every tick.
  - **Delay.** A message sent at step ``k`` to a receiver at range ``r`` (m, the true range at
    transmission) is heard ``latency + r / sound_speed`` s later: it is used at the first tick at or
    after that instant, and never before tick ``k + 1`` (the exchange of the lockstep clock, where
    step ``k``'s answers travel with the bundles of step ``k + 1``): :func:`delivery_step`.
  - **Range.** Beyond ``max_range`` a message is never heard; within it a message is lost to a
    receiver with the logistic probability
    ``p(r) = 1 / (1 + exp(-(r - loss_range_50) / loss_range_width))`` (50 % at ``loss_range_50``,
    from 12 % to 88 % over ``+-2 widths``), drawn independently per receiver
    (:func:`range_lost`), on top of the broadcast loss: a message reaches a receiver with
    probability ``(1 - loss_probability) (1 - p(r))``.

Every draw is a hash of (seed, sender, [receiver,] step) rather than a random stream, so it does not
depend on the order in which messages arrive. ``loss_probability`` is a broadcast loss, lost for every
receiver (:func:`message_lost`): each receiver draws it itself from the shared hash, as a modem that
heard a slot's packet fail its check, and so knows the sender was not heard (its older message no
longer stands in). A message lost to range is silent: the receiver cannot tell it from one still in
the water, and goes on predicting from the sender's last message until ``[comms] timeout``
(:mod:`vehicle.guidance.neighbour_prediction`).
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from common.scenario import Comms, CommsMedium

#: Slack in ticks when a time falls on a tick: a slot start of 8.0 s at 10 Hz is tick 80, not 81.
_TICK_EPS = 1e-9

T = TypeVar("T")


def message_lost(seed: int, sender: int, step: int, loss: float) -> bool:
    """Whether vehicle ``sender``'s (1-based) NavState of ``step`` is lost, with probability ``loss``;
    lost for every receiver (a broadcast)."""
    if loss <= 0.0:
        return False
    if loss >= 1.0:
        return True
    digest = hashlib.blake2b(struct.pack("<qiq", seed, sender, step), digest_size=8).digest()
    return int.from_bytes(digest, "little") / 2.0**64 < loss


def range_loss_probability(r: float, comms: Comms) -> float:
    """Probability that a message is lost to a receiver at range ``r`` (m): the logistic of the
    module docstring, 1 beyond ``max_range``, 0 on the ``ideal`` medium."""
    if comms.medium is CommsMedium.IDEAL:
        return 0.0
    if r > comms.max_range:
        return 1.0
    if math.isinf(comms.loss_range_50):
        return 0.0
    z = (r - comms.loss_range_50) / comms.range_width
    if z > 700.0:  # exp(-z) underflows to 0, exp(z) overflows: p is 1 to double precision
        return 1.0
    return 1.0 / (1.0 + math.exp(-z))


def range_lost(seed: int, sender: int, receiver: int, step: int, r: float, comms: Comms) -> bool:
    """Whether ``sender``'s message of ``step`` is lost to ``receiver`` (both 1-based) at range
    ``r`` m (:func:`range_loss_probability`); an independent draw per receiver."""
    p = range_loss_probability(r, comms)
    if p <= 0.0:
        return False
    if p >= 1.0:
        return True
    digest = hashlib.blake2b(struct.pack("<qiiq", seed, sender, receiver, step), digest_size=8,
                             person=b"shoal-range").digest()
    return int.from_bytes(digest, "little") / 2.0**64 < p


def slot_length(comms: Comms, n: int) -> float:
    """s of one TDMA slot for a fleet of ``n``: ``tdma_slot``, or the cycle shared evenly."""
    return comms.tdma_slot if comms.tdma_slot is not None else comms.tdma_period / max(n, 1)


def transmits(sender: int, step: int, comms: Comms, n: int, control_rate: float) -> bool:
    """Whether vehicle ``sender`` (1-based) of a fleet of ``n`` transmits its state of ``step``.

    Parameters
    ----------
    sender : 1..n
    step : control tick (ticks of ``1 / control_rate`` s from t = 0)
    comms : the scenario's ``[comms]``
    n : fleet size (fixes the default slot length)
    control_rate : Hz
    """
    if comms.medium is CommsMedium.IDEAL or comms.tdma_period <= 0.0:
        return True
    period = comms.tdma_period * control_rate  # ticks, not necessarily whole
    phase = step - (sender - 1) * slot_length(comms, n) * control_rate
    if phase < -_TICK_EPS:
        return False  # before its first slot
    # The first tick at or after a slot start: the cycle count changes between the last tick and this.
    return math.floor(phase / period + _TICK_EPS) != math.floor((phase - 1.0) / period + _TICK_EPS)


def delivery_step(step: int, r: float, comms: Comms, control_rate: float) -> int:
    """The tick at which a message sent at ``step`` is used by a receiver at range ``r`` m."""
    if comms.medium is CommsMedium.IDEAL:
        return step + 1
    delay = (comms.latency + r / comms.sound_speed) * control_rate  # ticks
    return step + max(1, math.ceil(delay - _TICK_EPS))


@dataclass
class AcousticChannel(Generic[T]):
    """The messages in the water: what is sent at a tick, and what each receiver hears at a tick.

    The one stateful piece of the medium, used alike by the simulator's relay and the lab runner,
    so both deliver the same messages at the same ticks. ``T`` is the caller's message (a
    :class:`~common.wire.NavState`, or the lab's tuple). Deterministic: every decision is one of the
    pure functions above, and a receiver gets its messages ordered by (step, sender).
    """

    comms: Comms
    n: int
    control_rate: float
    seed: int
    # receiver (1-based) -> [(delivery step, sent step, sender, message)]
    _flight: dict[int, list[tuple[int, int, int, T]]] = field(default_factory=dict)

    def may_send(self, sender: int, step: int) -> bool:
        """Whether ``sender``'s state of ``step`` goes into the water (its TDMA slot)."""
        return transmits(sender, step, self.comms, self.n, self.control_rate)

    def send(self, sender: int, step: int, message: T, positions: NDArray[np.float64]) -> None:
        """Put ``sender``'s message of ``step`` in the water if its slot allows it.

        ``positions`` (n, 3) NED m are the true positions at ``step``: the ranges at transmission.
        Receivers beyond ``max_range``, or that lose it to range, never get it.
        """
        if not self.may_send(sender, step):
            return
        p = positions[sender - 1]
        for receiver in range(1, self.n + 1):
            if receiver == sender:
                continue
            r = float(np.linalg.norm(positions[receiver - 1] - p))
            if range_lost(self.seed, sender, receiver, step, r, self.comms):
                continue
            due = delivery_step(step, r, self.comms, self.control_rate)
            self._flight.setdefault(receiver, []).append((due, step, sender, message))

    def receive(self, receiver: int, step: int) -> list[tuple[int, T]]:
        """The messages ``receiver`` hears at tick ``step`` (those due by then, once each), as
        ``(sender, message)`` ordered by sent step, then sender."""
        flight = self._flight.get(receiver)
        if not flight:
            return []
        due = sorted((f for f in flight if f[0] <= step), key=lambda f: (f[1], f[2]))
        if due:
            self._flight[receiver] = [f for f in flight if f[0] > step]
        return [(sender, msg) for _, _, sender, msg in due]

