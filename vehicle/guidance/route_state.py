"""What the formation's route guidance (the ``planned`` controller) tells the rest of the vehicle.

The route guide sits between the user's mission and the paper's law: it may give the formation
centre intermediate waypoints of its own around what the sonar has seen, change the formation's
shape for a gap, hold when no route exists, or give up a mission item that the map shows inside an
obstacle. The law flies :attr:`RouteState.target_ned`; the operator side (STATUSTEXT, MISSION_CURRENT,
the vehicle status) reads :attr:`RouteState.status` and :attr:`RouteState.events`.

Intermediate waypoints are the vehicles' own: they never enter the mission a ground station uploads
or downloads, and MISSION_CURRENT / MISSION_ITEM_REACHED keep reporting the user's items.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from common.auv_model import FloatArray
from common.scenario import FormationShape


class RouteStatus(Enum):
    """How the formation centre is being led to the user's current item."""

    DIRECT = 0  # straight at the user's item: nothing seen in the way
    DETOUR = 1  # along a planned route of intermediate waypoints around what has been seen
    NO_ROUTE = 2  # no route found on the map: the formation holds rather than push into the obstacle
    ITEM_BLOCKED = 3  # the user's item lies inside an obstacle on the map: it is given up


class RouteEventKind(Enum):
    """A change an operator should hear of (one STATUSTEXT each, naming the item where there is one)."""

    REPLANNED = 0  # a new route (version) for the leg to ``item``
    NO_ROUTE = 1  # no route to ``item``: holding
    ITEM_BLOCKED = 2  # ``item`` is inside an obstacle on the map: skipped (or stand-off if last)
    SHAPE_CHANGED = 3  # the formation changes shape to pass a gap
    SHAPE_RESTORED = 4  # the formation is back to its own shape


@dataclass(frozen=True)
class RouteEvent:
    kind: RouteEventKind
    item: int  # the user's mission item (0-based index of the route's waypoints) the event is about
    text: str  # the operator's one line (STATUSTEXT), at most 50 characters where possible


@dataclass(frozen=True)
class RouteState:
    """The route guide's answer for one tick, the same on every vehicle that flies one plan."""

    status: RouteStatus
    item: int  # the user's item the formation is heading for (0-based)
    target_ned: FloatArray  # (3,) NED m: where the formation centre is led this tick
    shape: FormationShape  # the shape the formation flies now (may differ from the scenario's)
    spacing_m: float  # the slot spacing flown now, m
    version: int  # the agreed plan's version (0: no plan)
    events: tuple[RouteEvent, ...] = ()  # what changed at this tick
