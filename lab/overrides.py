"""``--set dotted.key=VALUE`` overrides of a scenario file, applied to the decoded TOML before validation.

An override replaces (or adds) one value in the TOML document; the document is then validated by
:func:`common.scenario.parse_scenario` exactly as a file would be, so a bad value or a misspelt key
raises :class:`~common.scenario.ScenarioError` naming the file and the dotted field::

    sensors.sonar.max_range=40          -> [sensors.sonar] max_range = 40
    world.current=[0.3, 0, 0]           -> [world] current = [0.3, 0, 0]
    comms.loss_probability=0.2
    controller.kind=apf                 -> a bare word is a string ("apf")
    world.obstacles.0.radius=5          -> an integer part indexes an array of tables

``VALUE`` is a TOML value (number, boolean, quoted string, array, inline table). As a convenience a
bare word (letters, digits, ``_`` and ``-``, starting with a letter) that is not a TOML value is taken
as a string, so ``controller.kind=apf`` needs no shell-quoted ``"apf"``; anything else that does not
parse (``max_range=4O``) is an error.
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from common.scenario import Scenario, parse_scenario, read_scenario_file, resolve_scenario_path

_BARE_WORD = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")
_KEY_PART = re.compile(r"[A-Za-z0-9_\-]+")


class OverrideError(ValueError):
    """A malformed ``KEY=VALUE`` override, or one whose path does not fit the document."""

    def __init__(self, item: str, reason: str) -> None:
        super().__init__(f"--set {item!r}: {reason}")
        self.item = item
        self.reason = reason


def parse_override(item: str) -> tuple[tuple[str, ...], Any]:
    """Split one ``dotted.key=VALUE`` string into its key path and its decoded value.

    Parameters
    ----------
    item
        The override as given on the command line.

    Returns
    -------
    tuple
        ``(parts, value)``: the dotted key split on ``.`` and the value decoded as TOML.

    Raises
    ------
    OverrideError
        No ``=``, an empty or malformed key, or a value that is not TOML (nor a bare word).
    """
    key, sep, raw = item.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep:
        raise OverrideError(item, "expected KEY=VALUE")
    if not key:
        raise OverrideError(item, "empty key before '='")
    parts = tuple(p.strip() for p in key.split("."))
    bad = [p for p in parts if not _KEY_PART.fullmatch(p)]
    if bad:
        raise OverrideError(item, f"malformed key {key!r} (dotted names of letters, digits, '_', '-')")
    if not raw:
        raise OverrideError(item, "empty value after '='")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if _BARE_WORD.fullmatch(raw):
            value = raw
        else:
            raise OverrideError(item, f"value {raw!r} is not a TOML value ({exc})") from None
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of a decoded TOML document with ``dotted.key=VALUE`` overrides applied in order.

    Missing tables on the way are created (the scenario validator then rejects unknown ones by name);
    an integer key part indexes into an array of tables (``world.obstacles.0.radius``).

    Parameters
    ----------
    data
        Decoded TOML document; not modified.
    overrides
        ``KEY=VALUE`` strings; a later one wins over an earlier one for the same key.

    Returns
    -------
    dict
        A new document (deep copy) with the overrides applied.

    Raises
    ------
    OverrideError
        A malformed item (see :func:`parse_override`) or a path through a value that is not a table
        or an array (``world.current.x=1``), or an array index out of range.
    """
    out = copy.deepcopy(data)
    for item in overrides:
        parts, value = parse_override(item)
        node: Any = out
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            where = ".".join(parts[:depth]) or "<top>"
            if isinstance(node, list):
                if not part.isdigit():
                    raise OverrideError(item, f"{where} is an array: index it with an integer, got {part!r}")
                idx = int(part)
                if idx >= len(node):
                    raise OverrideError(item, f"{where} has {len(node)} entries, no index {idx}")
                if last:
                    node[idx] = value
                else:
                    node = node[idx]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            else:
                raise OverrideError(item, f"{where} is a value ({node!r}), not a table")
    return out


def load_with_overrides(name_or_path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """Load a scenario like :func:`common.scenario.load_scenario`, with ``--set`` overrides applied.

    Parameters
    ----------
    name_or_path
        Shipped scenario name (``paper``, ``traps/line``) or path to a TOML file.
    overrides
        ``dotted.key=VALUE`` strings (see the module docstring).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        Unreadable file, or a field (from the file or an override) that fails validation; the message
        names the file and the dotted field.
    OverrideError
        A malformed override (a ``ValueError`` too).
    """
    path = resolve_scenario_path(str(name_or_path))
    data = apply_overrides(read_scenario_file(path), overrides)
    return parse_scenario(data, str(path), path.stem)
