"""Parameter files in MAVProxy's format, so that files move between ``shoal-gcs`` and MAVProxy.

MAVProxy's ``param save`` (pymavlink ``mavparm``) writes one ``NAME VALUE`` line per parameter,
sorted by name, the name left-justified in 16 columns; its ``param load`` strips ``#`` comments,
reads a comma as a space, skips blank lines and takes ``0x`` hexadecimal. :func:`write_params`
writes that layout (integers without a fraction, floats with the fewest digits that read back as
the same float32 instead of MAVProxy's ``%f``, which drops digits below 1e-6);
:func:`read_params` reads what either tool writes, and refuses a malformed line with its number
(MAVProxy prints "Invalid line" and goes on; a ground station that is about to change a vehicle
should not guess).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from common.mavlink.mission_item import f32
from gcs.mission_files import f32_text


class ParamFileError(ValueError):
    """A parameter file that cannot be read or written; ``str()`` is one line with the file and line."""


def format_value(value: float, integer: bool = False) -> str:
    if integer or (value == int(value) and abs(value) < 2**31):
        return str(int(value))
    return f32_text(f32(value))


def write_params(path: str | Path, values: Mapping[str, float], integer_names: set[str] | None = None) -> int:
    """Write ``values`` to ``path``; returns how many."""
    integer_names = integer_names or set()
    lines = [f"{name:<16.16s} {format_value(values[name], name in integer_names)}" for name in sorted(values)]
    try:
        Path(path).write_text("".join(line + "\n" for line in lines))
    except OSError as e:
        raise ParamFileError(f"{path}: cannot write: {e.strerror}") from None
    return len(lines)


def read_params(path: str | Path) -> dict[str, float]:
    """The ``NAME VALUE`` pairs of a MAVProxy parameter file, in file order."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ParamFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ParamFileError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    out: dict[str, float] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip().replace(",", " ")
        if not line:
            continue
        cols = line.split()
        if len(cols) != 2:
            raise ParamFileError(f"{path}: line {lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, text_value = cols
        if len(name) > 16:
            raise ParamFileError(f"{path}: line {lineno}: parameter name {name!r} is longer than 16 "
                                 "characters")
        try:
            hexadecimal = text_value.lower().startswith("0x")
            value = float(int(text_value[2:], 16)) if hexadecimal else float(text_value)
        except ValueError:
            raise ParamFileError(f"{path}: line {lineno}: {name}: {text_value!r} is not a number") from None
        if not math.isfinite(value):
            raise ParamFileError(f"{path}: line {lineno}: {name}: {text_value!r} is not a finite number")
        if name in out:
            raise ParamFileError(f"{path}: line {lineno}: {name} appears twice")
        out[name] = value
    return out
