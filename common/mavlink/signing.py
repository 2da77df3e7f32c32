"""The MAVLink 2 signing key of a passphrase, derived as MAVProxy derives it.

The key is SHA-256 of the passphrase's ASCII bytes (``passphrase_to_key`` in MAVProxy's
``modules/mavproxy_signing.py``, used by ``signing setup PASSPHRASE`` and ``signing key
PASSPHRASE``), 32 bytes, the length MAVLink 2 signing takes.

A passphrase file holds the passphrase as it would be typed after MAVProxy's ``signing setup``:
surrounding whitespace (the newline) is dropped, as MAVProxy strips its command line; whitespace
inside is refused, since MAVProxy's command line would split it into several words (and quoting
makes the quotes part of the passphrase); the text must be ASCII.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Final

KEY_BYTES: Final = 32  #: a MAVLink 2 signing key's length


class SigningKeyError(ValueError):
    """A passphrase, or a passphrase file, that cannot give a key; ``str()`` is one line."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of ``passphrase``: SHA-256 of its ASCII bytes.

    Raises
    ------
    SigningKeyError
        For non-ASCII text (MAVProxy would fail to encode it).
    """
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningKeyError("a signing passphrase must be ASCII (MAVProxy encodes it as ASCII)") from None
    return hashlib.sha256(raw).digest()


def key_from_passphrase_file(path: str | Path) -> bytes:
    """The signing key of the passphrase stored in ``path`` (see the module docstring).

    Raises
    ------
    SigningKeyError
        Naming the path, for a missing, unreadable or empty file, whitespace inside the passphrase
        or non-ASCII text.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"signing passphrase file {path} does not exist") from None
    except OSError as e:
        raise SigningKeyError(f"cannot read signing passphrase file {path}: {e.strerror}") from None
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing passphrase file {path} is not ASCII "
                              "(MAVProxy encodes the passphrase as ASCII)") from None
    if not text:
        raise SigningKeyError(f"signing passphrase file {path} is empty")
    if any(c.isspace() for c in text):
        raise SigningKeyError(f"the passphrase in {path} contains whitespace: MAVProxy's "
                              "'signing setup PASSPHRASE' takes a single word")
    return key_from_passphrase(text)
