"""Simulated loss of the neighbour-state messages (acoustic modem), shared by the vehicle process and
the lab runner so that both lose exactly the same messages for a seed.

A message is an acoustic broadcast: when it is lost, it is lost for every receiver. The decision is
a hash of (seed, sender, step) rather than a random stream, so it does not depend on the order in
which messages arrive, and a receiver can tell that a message it has not (yet) seen will never come.
"""

from __future__ import annotations

import hashlib
import struct


def message_lost(seed: int, sender: int, step: int, loss: float) -> bool:
    """Whether vehicle ``sender``'s (1-based) NavState of ``step`` is lost, with probability ``loss``."""
    if loss <= 0.0:
        return False
    if loss >= 1.0:
        return True
    digest = hashlib.blake2b(struct.pack("<qiq", seed, sender, step), digest_size=8).digest()
    return int.from_bytes(digest, "little") / 2.0**64 < loss
