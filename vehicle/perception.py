"""Obstacle reference points ``p_t`` (eq. 19) from the vehicle's own multibeam sonar returns.

A return ``r`` on beam ``(layer, beam)`` with body direction ``b`` lies at ``p + r R(theta, psi) b`` in
NED, using the vehicle's *estimated* pose at the scan time -- the vehicle never sees the obstacle list.
Returns are kept for ``memory_s`` seconds (the fan is only 120 deg wide: an obstacle abeam must not be
forgotten the moment it leaves the fan) in a fixed-size ring buffer, and only those within a vertical
band around the vehicle count, as the paper's reference points lie "in the same plane as the AUV"
(the seafloor is not an obstacle for the horizontal field).

Many returns come off one obstacle, and summing the repulsion of all of them would make a large
obstacle's field grow with the number of beams that hit it. So the reference points are the nearest
remembered return in each of ``sectors`` equal bearing sectors around the vehicle: a handful per
obstacle, one per direction, whatever the beam count.
"""

from __future__ import annotations

import numpy as np

from common.auv_model import FloatArray, body_to_ned
from common.scenario import Sonar


class ObstacleMemory:
    """Recent sonar returns of one vehicle, in NED, with their time stamps."""

    def __init__(self, sonar: Sonar, memory_s: float = 30.0, capacity: int = 2048,
                 vertical_band: float = 4.0, sectors: int = 36) -> None:
        self.directions = sonar.directions().reshape(-1, 3)  # (L*B, 3) body frame
        self.memory_s = memory_s
        self.vertical_band = vertical_band
        self.sectors = sectors
        self.points = np.full((capacity, 3), np.nan)
        self.times = np.full(capacity, -np.inf)
        self._head = 0

    def add_scan(self, t: float, ranges: FloatArray, position: FloatArray, theta: float,
                 psi: float) -> None:
        """Store the returns of one fan; ``ranges`` (layers, beams) m with NaN for no return.

        Only returns in the vehicle's plane are kept, and of those the nearest per bearing sector:
        the memory then holds tens of points per scan, not hundreds, at no loss for the field.
        """
        flat = np.asarray(ranges, dtype=float).reshape(-1)
        hit = np.isfinite(flat)
        if not hit.any():
            return
        body = self.directions[hit] * flat[hit, None]
        n = body.shape[0]
        ned = position + body_to_ned(np.full(n, theta), np.full(n, psi), body)
        ned = self._nearest_per_sector(ned, position)
        n = ned.shape[0]
        idx = (self._head + np.arange(n)) % self.points.shape[0]
        self.points[idx] = ned
        self.times[idx] = t
        self._head = int((self._head + n) % self.points.shape[0])

    def _nearest_per_sector(self, pts: FloatArray, position: FloatArray,
                            radius: float = np.inf) -> FloatArray:
        rel = pts - position
        dist = np.hypot(rel[:, 0], rel[:, 1])
        keep = (dist <= radius) & (np.abs(rel[:, 2]) <= self.vertical_band)
        if not keep.any():
            return np.zeros((0, 3))
        pts, rel, dist = pts[keep], rel[keep], dist[keep]
        sector = ((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * self.sectors).astype(int)
        sector = np.minimum(sector, self.sectors - 1)
        order = np.lexsort((dist, sector))
        first = np.ones(order.shape[0], dtype=bool)
        first[1:] = sector[order][1:] != sector[order][:-1]
        return pts[order[first]]

    def reference_points(self, t: float, position: FloatArray, radius: float) -> FloatArray:
        """Nearest fresh return per bearing sector within ``radius`` m (K, 3), NED m."""
        fresh = self.times >= t - self.memory_s
        return self._nearest_per_sector(self.points[fresh], position, radius)
