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

The query runs once per vehicle per control tick and the scan once per sonar ping, on a few hundred
remembered points, so both are compiled :func:`~common.kernel.kernel` loops over the preallocated ring
(``points`` (capacity, 3), ``times`` (capacity,)); nothing grows or is concatenated. They choose the
same points, in the same order (ascending sector), as sorting by sector then distance would: distances
are ``hypot`` of the north and east offsets, ties go to the earlier beam or the lower ring slot, and
the shortcuts below (squared distances, an arctangent polynomial, bisecting a ring in time order) only
decide where the exact computation provably agrees. Bearings are binned with libm's ``atan2``; numpy's
``np.arctan2`` may use SIMD code one ulp away, which bins differently only within ~1e-15 rad of a sector
boundary.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from common.auv_model import FloatArray
from common.kernel import kernel
from common.scenario import Sonar

IndexArray = NDArray[np.int64]

#: Relative margin of the squared-distance decisions in :func:`_nearest_per_sector`. Distances are
#: ``hypot(dn, de)`` (as ``np.hypot`` gives them); ``dn^2 + de^2`` is within a few ulp of its square, so
#: a comparison of squares that clears this margin has the same outcome, and only near ties and points
#: at the radius' edge pay for ``hypot``. Squares outside [_R2_MIN, _R2_MAX] (underflow, overflow, NaN)
#: always take the exact way.
_MARGIN = 1e-9
_R2_MIN = 1e-280
_R2_MAX = 1e280

#: Error bound of the arctangent polynomial in :func:`_sector_fast`, rad: Abramowitz & Stegun 4.4.49 quote
#: 1e-5 on [0, 1]; with their rounded coefficients it reaches 1.15e-5 (checked in the tests).
_ATAN_POLY_ERROR = 2e-5
#: Bearings within this many times _ATAN_POLY_ERROR of a sector boundary are binned with ``atan2``.
_ATAN_GUARD = 10.0


@kernel
def _atan_unit(a: float) -> float:
    """``atan(a)`` for ``a`` in [0, 1], to within :data:`_ATAN_POLY_ERROR` rad (A&S 4.4.49)."""
    a2 = a * a
    return a * (0.9998660 + a2 * (-0.3302995 + a2 * (0.1801410 + a2 * (-0.0851330 + a2 * 0.0208351))))


#: :func:`_sector_fast`'s answer for a bearing too near a sector boundary (or NaN) to bin by polynomial.
_NEAR_BOUNDARY = -2


@kernel
def _sector_fast(dn: float, de: float, sectors: int) -> int:
    """Bearing sector of the horizontal offset ``(dn, de)`` m (NED), or :data:`_NEAR_BOUNDARY`.

    Branch-free, so that a loop of it vectorises: the bearing comes from the arctangent polynomial and
    is binned as in :func:`_sector_exact` wherever it is clear of every sector boundary by the guard;
    there the two agree. Else (and for NaN or a zero offset) it returns :data:`_NEAR_BOUNDARY`.
    """
    ax, ay = abs(dn), abs(de)
    steep = ay > ax
    big = ay if steep else ax
    small = ax if steep else ay
    # The angle to the nearest axis, in [0, pi/4]; NaN for (0, 0). That NaN is spelled out rather than
    # left to 0 / 0, which gives it compiled (numpy's error model) but raises under NUMBA_DISABLE_JIT.
    b = _atan_unit(small / big if big > 0.0 else math.nan)
    b = 0.5 * math.pi - b if steep else b
    b = math.pi - b if dn < 0.0 else b
    b = -b if de < 0.0 else b
    v = (b + math.pi) * (sectors / (2 * math.pi))
    # Clipped, so that int() is defined; np.floor, as NaN passes through it (math.floor raises without the
    # JIT) and fails the clearance test below.
    whole = min(max(np.floor(v), 0.0), sectors - 1.0)
    guard = _ATAN_GUARD * _ATAN_POLY_ERROR * (sectors / (2 * math.pi))
    clear = guard < v - whole < 1.0 - guard  # False for NaN
    return int(whole) if clear else _NEAR_BOUNDARY


@kernel
def _sector_exact(dn: float, de: float, sectors: int) -> int:
    """Bearing sector of the horizontal offset ``(dn, de)`` m (NED), -1 for a NaN bearing.

    The bearing ``atan2(de, dn)`` in [-pi, pi] is mapped onto ``sectors`` equal sectors, sector 0 from
    -pi (due south, counting clockwise seen from above), pi itself into the last.
    """
    v = (math.atan2(de, dn) + math.pi) / (2 * math.pi) * sectors
    if not v >= 0.0:
        return -1
    return min(int(v), sectors - 1)


@kernel
def _live_spans(times: FloatArray, t_min: float, head: int, in_order: bool) -> tuple[int, int, int, int]:
    """The ring slots that can hold a point stamped at or after ``t_min``, as ascending spans.

    ``in_order`` promises that the time stamps are non-decreasing in ring order (from ``head``, the
    oldest slot, round to ``head - 1``, the newest), which holds while scans are added in time order:
    the remembered points are then the newest few, found by bisection. Otherwise, every slot.

    Returns
    -------
    ``(lo1, hi1, lo2, hi2)`` for :func:`_nearest_per_sector`: slots ``[lo1, hi1)`` then ``[lo2, hi2)``.
    """
    n = times.shape[0]
    if not in_order:
        return 0, n, n, n
    lo, hi = 0, n  # the first ring position k (slot (head + k) % n) stamped at or after t_min
    while lo < hi:
        mid = (lo + hi) // 2
        if times[(head + mid) % n] >= t_min:
            hi = mid
        else:
            lo = mid + 1
    first = (head + lo) % n
    if lo == n:
        return 0, 0, 0, 0
    if first < head:
        return first, head, head, head
    return 0, head, first, n  # wraps past the end (or, lo == 0 and first == head, the whole ring)


@kernel
def _nearest_per_sector(points: FloatArray, times: FloatArray, t_min: float,
                        spans: tuple[int, int, int, int], position: FloatArray, radius: float, band: float,
                        sectors: int) -> IndexArray:
    """Index of the nearest counted point in each bearing sector around ``position``.

    A point counts if it is stamped at or after ``t_min`` and lies within ``band`` m vertically and
    ``radius`` m horizontally (``hypot`` of the north and east offsets) of ``position``. Of equally
    near points in a sector, the one with the lowest index wins.

    Parameters
    ----------
    points : (M, 3) candidate points, NED m
    times : (M,) their time stamps, s
    t_min : oldest time stamp that counts, s
    spans : ``(lo1, hi1, lo2, hi2)``, ascending: only indices in ``[lo1, hi1)`` and ``[lo2, hi2)`` are
        looked at (see :func:`_live_spans`)
    position : (3,) centre, NED m
    radius : horizontal radius, m
    band : vertical band, m
    sectors : number of bearing sectors (see :func:`_sector_exact`)

    Returns
    -------
    (sectors,) int64 index into ``points`` per sector, -1 where no point counts.
    """
    best = np.full(sectors, -1, dtype=np.int64)
    best_r2 = np.zeros(sectors)  # squared horizontal distance of ``best``, m^2
    if not radius >= 0.0:  # nothing is within a negative (or NaN) radius
        return best
    pn, pe, pd = position[0], position[1], position[2]
    rr = radius * radius
    squares_ok = _R2_MIN <= rr <= _R2_MAX or radius == math.inf
    rr_in, rr_out = rr * (1.0 - _MARGIN), rr * (1.0 + _MARGIN)
    lo1, hi1, lo2, hi2 = spans
    m = (hi1 - lo1) + (hi2 - lo2)
    # 1. The candidates, in index order: live, in the band, within the radius.
    cand = np.empty(m, dtype=np.int64)
    cand_dn, cand_de, cand_r2 = np.empty(m), np.empty(m), np.empty(m)  # offsets (m) and their squares
    k = 0
    for part in range(2):
        lo, hi = (lo1, hi1) if part == 0 else (lo2, hi2)
        for i in range(lo, hi):
            if not times[i] >= t_min:
                continue
            dn, de, dd = points[i, 0] - pn, points[i, 1] - pe, points[i, 2] - pd
            if not abs(dd) <= band:  # also drops the NaN of never written slots
                continue
            r2 = dn * dn + de * de
            # hypot(dn, de) <= radius, from the squares where they are conclusive.
            if _R2_MIN <= r2 <= _R2_MAX and squares_ok:
                if r2 > rr_out or (r2 >= rr_in and not math.hypot(dn, de) <= radius):
                    continue
            elif not math.hypot(dn, de) <= radius:
                continue
            cand[k], cand_dn[k], cand_de[k], cand_r2[k] = i, dn, de, r2
            k += 1
    # 2. Their sectors, in a loop of its own that vectorises; atan2 only in step 3, where needed.
    sector = np.empty(k, dtype=np.int64)
    for j in range(k):
        sector[j] = _sector_fast(cand_dn[j], cand_de[j], sectors)
    # 3. The nearest per sector: strictly nearer than the sector's best, else the lower index stays.
    for j in range(k):
        i, dn, de, r2 = cand[j], cand_dn[j], cand_de[j], cand_r2[j]
        s = sector[j]
        if s == _NEAR_BOUNDARY:
            s = _sector_exact(dn, de, sectors)
        if s < 0:  # NaN bearing: only from overflowed (non-physical) coordinates
            continue
        b = best[s]
        if b >= 0:
            b2 = best_r2[s]
            if _R2_MIN <= r2 <= _R2_MAX and _R2_MIN <= b2 <= _R2_MAX:
                if r2 > b2 * (1.0 + _MARGIN):
                    continue
                nearer = r2 < b2 * (1.0 - _MARGIN)
            else:
                nearer = False
            if not nearer and not math.hypot(dn, de) < math.hypot(points[b, 0] - pn, points[b, 1] - pe):
                continue
        best[s] = i
        best_r2[s] = r2
    return best


@kernel
def _store_scan(ranges: FloatArray, directions: FloatArray, position: FloatArray, theta: float,
                psi: float, t: float, band: float, sectors: int, points: FloatArray, times: FloatArray,
                head: int) -> int:
    """Write the nearest in-plane return per bearing sector of one fan into the ring; return the new head.

    Parameters
    ----------
    ranges : (L*B,) ranges of the fan, m, layer-major; non-finite (NaN) for no return
    directions : (L*B, 3) unit beam directions, body frame (x forward, y starboard, z down)
    position : (3,) vehicle position at the scan, NED m
    theta, psi : pitch and yaw at the scan, rad (roll is zero)
    t : scan time, s
    band : vertical band, m: returns further above or below ``position`` are dropped
    sectors : number of bearing sectors
    points, times : (C, 3) NED m and (C,) s, the ring, written in place at ``head``, ``head + 1``, ...
        (mod C) in ascending sector order
    head : next ring slot to write, in [0, C)
    """
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    n = ranges.shape[0]
    hits = np.empty((n, 3))  # NED m
    found = np.full(n, -math.inf)  # 0 for a return, -inf for none: the time stamps of the selection
    for i in range(n):
        r = ranges[i]
        if not math.isfinite(r):
            continue
        x, y, z = directions[i, 0] * r, directions[i, 1] * r, directions[i, 2] * r
        # Body to NED, R = R_z(psi) R_y(theta) (zero roll, Fossen 2021 eq. 2.18), the same operations
        # as common.auv_model.body_to_ned: h is the horizontal component along the heading.
        h = cth * x + sth * z
        hits[i, 0] = position[0] + (cps * h - sps * y)
        hits[i, 1] = position[1] + (sps * h + cps * y)
        hits[i, 2] = position[2] + (-sth * x + cth * z)
        found[i] = 0.0
    best = _nearest_per_sector(hits, found, 0.0, (0, n, n, n), position, math.inf, band, sectors)
    capacity = times.shape[0]
    for s in range(sectors):
        i = best[s]
        if i >= 0:
            points[head, 0], points[head, 1], points[head, 2] = hits[i, 0], hits[i, 1], hits[i, 2]
            times[head] = t
            head = (head + 1) % capacity
    return head


@kernel
def _nearest_live(points: FloatArray, times: FloatArray, head: int, in_order: bool, t_min: float,
                  position: FloatArray, radius: float, band: float, sectors: int) -> FloatArray:
    """The nearest ring point per bearing sector among those stamped at or after ``t_min``.

    Parameters
    ----------
    points, times : (C, 3) NED m and (C,) s, the ring (unwritten slots: NaN and -inf)
    head, in_order : the ring's next slot and whether it is in time order (see :func:`_live_spans`)
    t_min : oldest time stamp still remembered, s
    position : (3,) query position, NED m
    radius : horizontal influence radius, m
    band : vertical band, m
    sectors : number of bearing sectors

    Returns
    -------
    (K, 3) NED m, K <= ``sectors``: one point per non-empty sector, in ascending sector order; of
    equally near points in a sector, the one in the lowest ring slot.
    """
    best = _nearest_per_sector(points, times, t_min, _live_spans(times, t_min, head, in_order), position,
                               radius, band, sectors)
    k = 0
    for s in range(sectors):
        if best[s] >= 0:
            k += 1
    out = np.empty((k, 3))
    k = 0
    for s in range(sectors):
        i = best[s]
        if i >= 0:
            out[k, 0], out[k, 1], out[k, 2] = points[i, 0], points[i, 1], points[i, 2]
            k += 1
    return out


class ObstacleMemory:
    """Recent sonar returns of one vehicle, in NED, with their time stamps.

    Parameters
    ----------
    sonar : the vehicle's sonar, for its beam directions
    memory_s : how long a return is remembered, s
    capacity : ring size: past it, the newest returns overwrite the oldest
    vertical_band : returns further than this above or below the vehicle are ignored, m
    sectors : number of equal bearing sectors around the vehicle

    Attributes
    ----------
    points : (capacity, 3) remembered returns, NED m (NaN: never written)
    times : (capacity,) their scan times, s (-inf: never written)

    Both are written by :meth:`add_scan` only: the queries rely on the ring's layout.
    """

    def __init__(self, sonar: Sonar, memory_s: float = 30.0, capacity: int = 2048,
                 vertical_band: float = 4.0, sectors: int = 36) -> None:
        if capacity < 1 or sectors < 1:
            raise ValueError(f"capacity and sectors must be positive, got {capacity} and {sectors}")
        self.directions = np.ascontiguousarray(sonar.directions().reshape(-1, 3))  # (L*B, 3) body frame
        self.memory_s = memory_s
        self.vertical_band = vertical_band
        self.sectors = sectors
        self.points = np.full((capacity, 3), np.nan)
        self.times = np.full(capacity, -np.inf)
        self._head = 0  # next slot to write: the oldest
        self._newest = -math.inf  # latest scan time added, s
        self._in_order = True  # scans were added in time order: ``times`` rises from ``_head`` round

    def add_scan(self, t: float, ranges: FloatArray, position: FloatArray, theta: float,
                 psi: float) -> None:
        """Store the returns of one fan.

        Only returns in the vehicle's plane are kept, and of those the nearest per bearing sector:
        the memory then holds tens of points per scan, not hundreds, at no loss for the field.

        Parameters
        ----------
        t : scan time, s
        ranges : (layers, beams) ranges, m; NaN (any non-finite value) for no return
        position : (3,) vehicle position at the scan, NED m
        theta, psi : pitch and yaw at the scan, rad
        """
        flat = np.ascontiguousarray(ranges, dtype=np.float64).reshape(-1)
        if flat.shape[0] != self.directions.shape[0]:
            raise ValueError(f"expected {self.directions.shape[0]} ranges, got {flat.shape[0]}")
        if t >= self._newest:
            self._newest = t
        else:  # (or NaN) from now on, every query looks at the whole ring
            self._in_order = False
        self._head = _store_scan(flat, self.directions, np.ascontiguousarray(position, dtype=np.float64),
                                 float(theta), float(psi), float(t), float(self.vertical_band),
                                 self.sectors, self.points, self.times, self._head)

    def reference_points(self, t: float, position: FloatArray, radius: float) -> FloatArray:
        """Nearest remembered return per bearing sector within ``radius`` m horizontally.

        A return is remembered if its scan time is at least ``t - memory_s``.

        Parameters
        ----------
        t : current time, s
        position : (3,) vehicle position, NED m
        radius : influence radius, m

        Returns
        -------
        (K, 3) reference points, NED m, K <= ``sectors``, in ascending bearing sector order.
        """
        return _nearest_live(self.points, self.times, self._head, self._in_order, float(t - self.memory_s),
                             np.ascontiguousarray(position, dtype=np.float64), float(radius),
                             float(self.vertical_band), self.sectors)
