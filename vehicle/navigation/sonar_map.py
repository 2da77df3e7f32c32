"""What one vehicle has seen: a sparse occupancy map of its own and its neighbours' sonar returns.

Choice of map. The world is static and the sonar sees only obstacles (the seafloor is cut by the
vertical band of :class:`~vehicle.navigation.perception.ObstacleMemory`), so a cell is either *seen
occupied* or *not seen*: a log-odds grid would spend its free-space updates (every beam traced out to
its return) on telling "free" from "unknown", and the planner treats unknown water as free anyway.
The map is therefore the set of cells (``CELL_M`` square, horizontal NED) that hold at least one
return, in a hash keyed by the integer cell: unbounded in extent (a mission may go anywhere) but
bounded in size by what the vehicles have seen (an obstacle's outline, not its area), and exact to
merge: a neighbour's cell is the same integer pair. The planner cuts a bounded dense window out of it
(:meth:`SonarMap.window`).

What is shared. Each vehicle sends, in every NavState, a *digest* of at most ``DIGEST_CELLS`` cells
of its own: first the ones it has not sent yet (newest scans first in line), then, when none are
new, a rotation through everything it has seen, so that a cell whose message was lost is sent
again. Cells travel as int16 cell indices (``CELL_M`` = 2 m: +-65 km from the origin); a cell out of
that range is never sent (the vehicle still maps it). Receiving merges the cells into the map; a
neighbour's cells are not relayed further: the simulator's acoustic medium already broadcasts every
message to every vehicle.

Everything here is deterministic (insertion-ordered dicts of integer keys, no hashing of floats),
so the lab and the process stack map, share and plan alike bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from common.auv_model import BoolArray, FloatArray

CELL_M = 2.0  #: m, side of a map cell
DIGEST_CELLS = 12  #: cells per NavState digest at most (48 bytes)
_INT16 = 32767
_KEY_OFFSET = 1 << 31  # east cell index offset in the int64 key of add_scan

CellArray = NDArray[np.int16]  # (K, 2) cell indices (north, east)
Cells = CellArray | tuple[tuple[int, int], ...]  # a digest as an array, or as the wire carries it


def cell_of(north: float, east: float) -> tuple[int, int]:
    """The cell (north, east index) holding the horizontal point (``north``, ``east``) m NED."""
    return math.floor(north / CELL_M), math.floor(east / CELL_M)


def cell_centre(cell: tuple[int, int]) -> tuple[float, float]:
    """NED (north, east) m of a cell's centre."""
    return (cell[0] + 0.5) * CELL_M, (cell[1] + 0.5) * CELL_M


class SonarMap:
    """The occupied cells one vehicle knows of: its own returns and its neighbours' digests."""

    def __init__(self) -> None:
        self._cells: dict[tuple[int, int], None] = {}  # every occupied cell, in the order learnt
        self._own: list[tuple[int, int]] = []  # the cells this vehicle saw itself, in order
        self._unsent = 0  # index into _own of the first cell never sent
        self._rotation = 0  # index into _own of the next cell to send again
        self.revision = 0  # counts the changes
        self._occupied = np.zeros((0, 2), dtype=np.int64)  # occupied() as of revision _occupied_at
        self._occupied_at = 0

    def __len__(self) -> int:
        return len(self._cells)

    def add_points(self, points: FloatArray) -> int:
        """Mark the cells of sonar returns ``points`` (K, 3) NED m as occupied; how many were new."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p[:, 0]) & np.isfinite(p[:, 1])]
        return self._add_cells(np.floor(p[:, :2] / CELL_M))

    def add_scan(self, ranges: NDArray[np.floating], directions: FloatArray, position: FloatArray,
                 theta: float, psi: float, band: float) -> int:
        """Mark the cells of one fan's returns in the vehicle's plane; how many were new.

        Every beam's return counts (the obstacle memory keeps only the nearest per bearing sector,
        which leaves holes of a sector's width, 14 m at 80 m, in a far wall's outline).

        Parameters
        ----------
        ranges : (L*B,) ranges, m; non-finite for no return
        directions : (L*B, 3) unit beam directions, body frame (x forward, y starboard, z down)
        position : (3,) vehicle position at the scan, NED m
        theta, psi : pitch and yaw at the scan, rad (roll zero, as the obstacle memory has it)
        band : m, returns further above or below ``position`` are not obstacles in the plane
        """
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        ok = np.isfinite(r)
        if not ok.any():
            return 0
        b = directions[ok] * r[ok, None]
        cth, sth, cps, sps = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
        h = cth * b[:, 0] + sth * b[:, 2]
        down = -sth * b[:, 0] + cth * b[:, 2]
        keep = np.abs(down) <= band
        north = position[0] + cps * h[keep] - sps * b[keep, 1]
        east = position[1] + sps * h[keep] + cps * b[keep, 1]
        # np.unique(axis=0) of the (north, east) pairs, through one int64 key a cell (10x faster): the
        # key's order is the pairs' lexicographic order, east offset to be non-negative.
        n = np.floor(north / CELL_M).astype(np.int64)
        e = np.floor(east / CELL_M).astype(np.int64)
        key = np.unique((n << 32) + (e + _KEY_OFFSET))
        cells = np.column_stack([key >> 32, (key & 0xFFFFFFFF) - _KEY_OFFSET]).astype(np.float64)
        return self._add_cells(cells)

    def _add_cells(self, cells: NDArray[np.float64]) -> int:
        """Mark ``cells`` (K, 2) (whole-valued floats) seen by this vehicle."""
        new = 0
        for n, e in cells.tolist():
            c = (int(n), int(e))
            if c not in self._cells:
                self._cells[c] = None
                if abs(c[0]) <= _INT16 and abs(c[1]) <= _INT16:
                    self._own.append(c)
                new += 1
        if new:
            self.revision += 1
        return new

    def merge(self, cells: Cells) -> int:
        """Merge a neighbour's digest (K, 2) cell indices; how many cells were new."""
        new = 0
        for n, e in np.asarray(cells).reshape(-1, 2).tolist():
            c = (int(n), int(e))
            if c not in self._cells:
                self._cells[c] = None
                new += 1
        if new:
            self.revision += 1
        return new

    def digest(self) -> CellArray:
        """The next at most ``DIGEST_CELLS`` of this vehicle's own cells to send (K, 2) int16."""
        out: list[tuple[int, int]] = []
        while self._unsent < len(self._own) and len(out) < DIGEST_CELLS:
            out.append(self._own[self._unsent])
            self._unsent += 1
        if not out and self._own:
            for _ in range(min(DIGEST_CELLS, len(self._own))):
                self._rotation %= len(self._own)
                out.append(self._own[self._rotation])
                self._rotation += 1
        return np.array(out, dtype=np.int16).reshape(-1, 2)

    def occupied(self) -> NDArray[np.int64]:
        """Every occupied cell (M, 2) int64 (north, east index), in the order learnt (do not modify)."""
        if self._occupied_at != self.revision:
            self._occupied = np.array(list(self._cells), dtype=np.int64).reshape(-1, 2)
            self._occupied_at = self.revision
        return self._occupied

    def is_occupied(self, north: float, east: float, radius: float = 0.0) -> bool:
        """Whether a cell within ``radius`` m of the point (``north``, ``east``) NED m is occupied."""
        r = math.ceil(radius / CELL_M)
        cn, ce = cell_of(north, east)
        for dn in range(-r, r + 1):
            for de in range(-r, r + 1):
                if (cn + dn, ce + de) in self._cells:
                    cx, cy = cell_centre((cn + dn, ce + de))
                    if math.hypot(cx - north, cy - east) <= radius + CELL_M * 0.7072:
                        return True
        return False

    def window(self, lo: tuple[int, int], shape: tuple[int, int]) -> BoolArray:
        """The occupancy of cells ``lo`` .. ``lo + shape - 1`` as a dense (rows, cols) bool grid."""
        grid = np.zeros(shape, dtype=np.bool_)
        occ = self.occupied()
        if occ.shape[0]:
            r = occ[:, 0] - lo[0]
            c = occ[:, 1] - lo[1]
            inside = (r >= 0) & (r < shape[0]) & (c >= 0) & (c < shape[1])
            grid[r[inside], c[inside]] = True
        return grid
