"""The MAVLink 2 signing key of a passphrase file, derived as the vehicles and MAVProxy derive it.

The file holds the passphrase as it would be typed after MAVProxy's ``signing setup``: surrounding
whitespace (the newline) is dropped; whitespace inside is refused (MAVProxy's command line would
split it into several words); the text must be ASCII. The key is SHA-256 of the passphrase's
bytes (MAVProxy's ``passphrase_to_key``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path


class SigningKeyError(ValueError):
    """A passphrase file that cannot give a key; ``str()`` is one line naming the file."""


def key_from_passphrase(passphrase: str) -> bytes:
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningKeyError("a signing passphrase must be ASCII (MAVProxy encodes it as ASCII)") from None
    return hashlib.sha256(raw).digest()


def key_from_passphrase_file(path: str | Path) -> bytes:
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
        raise SigningKeyError(f"signing passphrase file {path} is not ASCII") from None
    if not text:
        raise SigningKeyError(f"signing passphrase file {path} is empty")
    if any(c.isspace() for c in text):
        raise SigningKeyError(f"the passphrase in {path} contains whitespace: MAVProxy's "
                              "'signing setup PASSPHRASE' takes a single word")
    return key_from_passphrase(text)
