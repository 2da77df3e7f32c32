"""Multibeam sonar: known geometries, attitude, culling against brute force, a scalar reference, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.scenario import Sonar
from sim.sonar import _SECTOR_CULL_MIN_KEPT, measured_ranges, true_ranges

NO_SPHERES = np.zeros((0, 4))
NO_CYLINDERS = np.zeros((0, 3))
FLOOR = 60.0
AT_30M = np.array([[0.0, 0.0, 30.0]])
LEVEL = np.zeros(1)


def _scan(sonar: Sonar, *, spheres: np.ndarray = NO_SPHERES, cylinders: np.ndarray = NO_CYLINDERS,
          position: np.ndarray = AT_30M, theta: float = 0.0, psi: float = 0.0) -> np.ndarray:
    """(L, B) ranges of one vehicle."""
    return true_ranges(position, np.array([theta]), np.array([psi]), sonar.directions(), spheres,
                       cylinders, FLOOR, sonar.max_range)[0]


def _reference(
    position: np.ndarray, theta: np.ndarray, psi: np.ndarray, directions: np.ndarray,
    spheres: np.ndarray, cylinders: np.ndarray, floor: float, max_range: float,
) -> np.ndarray:
    """Scalar ray caster written straight from the specification, for comparison."""
    n_layers, n_beams = directions.shape[:2]
    out = np.full((len(position), n_layers, n_beams), np.inf)
    for i, p in enumerate(position):
        ct, st, cp, sp = math.cos(theta[i]), math.sin(theta[i]), math.cos(psi[i]), math.sin(psi[i])
        rot = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
            [[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
        blinded = any(np.linalg.norm(p - s[:3]) <= s[3] for s in spheres) or any(
            np.linalg.norm(p[:2] - c[:2]) <= c[2] for c in cylinders)
        for layer in range(n_layers):
            for beam in range(n_beams):
                if blinded:
                    out[i, layer, beam] = 0.0
                    continue
                u = rot @ directions[layer, beam]
                hits = []
                if u[2] > 0.0:
                    hits.append((floor - p[2]) / u[2])
                for s in spheres:
                    oc = p - s[:3]
                    b, c = u @ oc, oc @ oc - s[3] ** 2
                    if b * b - c >= 0.0:
                        hits.append(-b - math.sqrt(b * b - c))
                for cyl in cylinders:
                    a = u[0] ** 2 + u[1] ** 2
                    oc2 = p[:2] - cyl[:2]
                    b, c = u[:2] @ oc2, oc2 @ oc2 - cyl[2] ** 2
                    if a > 0.0 and b * b - a * c >= 0.0:
                        hits.append((-b - math.sqrt(b * b - a * c)) / a)
                # A return must lie ahead, within range and inside the water column.
                in_water = [t for t in hits if -1e-9 <= p[2] + t * u[2] <= floor + 1e-9]
                valid = [t for t in in_water if 0.0 <= t <= max_range]
                out[i, layer, beam] = min(valid, default=np.inf)
    return out


def _brute_force(
    position: np.ndarray, theta: np.ndarray, psi: np.ndarray, directions: np.ndarray,
    spheres: np.ndarray, cylinders: np.ndarray, floor: float, max_range: float,
) -> np.ndarray:
    """Plain numpy, no culling: every beam of every vehicle against every obstacle and the seafloor.

    Textbook near roots ``(-b' - sqrt(b'^2 - a c)) / a`` of ``|p + t u - centre|^2 = r^2`` (horizontal
    components only for a cylinder); a return counts if it lies ahead, within range and inside the
    water column ``0 <= down <= floor``. (N, L, B) m, inf = none, 0 on every beam of a vehicle inside an
    obstacle.
    """
    n_layers, n_beams = directions.shape[:2]
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    zero, one = np.zeros_like(theta), np.ones_like(theta)
    rz = np.array([[cp, -sp, zero], [sp, cp, zero], [zero, zero, one]]).transpose(2, 0, 1)
    ry = np.array([[ct, zero, st], [zero, one, zero], [-st, zero, ct]]).transpose(2, 0, 1)
    u = np.einsum("nij,kj->nki", rz @ ry, directions.reshape(-1, 3))  # (N, K, 3) NED
    p = position[:, None, None, :]  # (N, 1, 1, 3)
    hits = []  # (N, K, M) candidate ranges per obstacle kind, NaN = no intersection
    with np.errstate(invalid="ignore", divide="ignore"):
        for centre, radius in ((spheres[:, :3], spheres[:, 3]), (cylinders[:, :2], cylinders[:, 2])):
            dims = centre.shape[1]  # 3 for a sphere, 2 (north, east) for a cylinder
            oc = p[..., :dims] - centre[None, None, :, :]  # (N, 1, M, dims)
            ud = u[:, :, None, :dims]  # (N, K, 1, dims)
            a = (ud**2).sum(-1)
            half_b = (ud * oc).sum(-1)
            c = (oc**2).sum(-1) - radius**2
            t = (-half_b - np.sqrt(half_b**2 - a * c)) / a  # NaN: no real root, or a = 0
            depth = p[..., 2] + t * u[:, :, None, 2]
            hits.append(np.where((t >= 0.0) & (depth >= 0.0) & (depth <= floor), t, np.nan))
        t_floor = np.where(u[..., 2] > 0.0, (floor - position[:, None, 2]) / u[..., 2], np.nan)
    candidates = np.concatenate([*hits, t_floor[..., None]], axis=-1)
    candidates = np.where(candidates <= max_range, candidates, np.inf)  # NaN compares False
    out = candidates.min(axis=-1)
    in_sphere = np.linalg.norm(position[:, None, :] - spheres[None, :, :3], axis=-1) <= spheres[:, 3]
    in_cylinder = np.linalg.norm(position[:, None, :2] - cylinders[None, :, :2], axis=-1) <= cylinders[:, 2]
    out[in_sphere.any(axis=1) | in_cylinder.any(axis=1)] = 0.0
    return out.reshape(-1, n_layers, n_beams)


def _cross_check_world(seed: int) -> tuple[np.ndarray, ...]:
    """Vehicles anywhere in the water column (some on the surface or the floor), at any pitch, among
    obstacles of both kinds: a dense cluster around them (so the sector cull runs), spheres crossing
    the surface and the seafloor, far ones, and two vehicles inside an obstacle."""
    rng = np.random.default_rng(seed)
    n = 12
    pos = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(0.0, FLOOR, n)])
    pos[0, 2], pos[1, 2] = 0.0, FLOOR
    theta = rng.uniform(-0.5, 0.5, n)
    theta[2:5] = [1.5, -1.45, 0.0]  # steep up, steep down (fan beyond vertical: no sector cull), level
    psi = rng.uniform(-math.pi, math.pi, n)
    m = 40
    spheres = np.column_stack([rng.uniform(-120, 120, (m, 2)), rng.uniform(-8.0, FLOOR + 8.0, m),
                               rng.uniform(0.5, 10.0, m)])
    cylinders = np.column_stack([rng.uniform(-120, 120, (m, 2)), rng.uniform(0.5, 10.0, m)])
    # The last two vehicles sit inside a sphere and inside a cylinder's footprint.
    spheres = np.vstack([spheres, [*(pos[-1] + [0.5, -0.5, 0.3]), 2.0]])
    cylinders = np.vstack([cylinders, [pos[-2, 0] - 1.0, pos[-2, 1], 1.5]])
    return pos, theta, psi, spheres, cylinders


def _random_world(seed: int, n_vehicles: int = 6) -> tuple[np.ndarray, ...]:
    """Vehicles with random attitudes among obstacles, some close, some crossing the surface."""
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-60, 60, (n_vehicles, 2)), rng.uniform(1.0, 58.0, n_vehicles)])
    theta = rng.uniform(-0.6, 0.6, n_vehicles)
    theta[0] = 1.45  # nose almost straight up: the fan wraps, no sector cull for this one
    psi = rng.uniform(-math.pi, math.pi, n_vehicles)
    m = 60
    spheres = np.column_stack([rng.uniform(-150, 150, (m, 2)), rng.uniform(-3.0, 63.0, m),
                               rng.uniform(0.5, 8.0, m)])
    cylinders = np.column_stack([rng.uniform(-150, 150, (m, 2)), rng.uniform(0.5, 8.0, m)])
    # Obstacles just beside, above, below and behind the first vehicles.
    near = pos[1:4] + rng.normal(0.0, 6.0, (3, 3))
    spheres = np.vstack([spheres, np.column_stack([near, np.full(3, 4.0)])])
    cylinders = np.vstack([cylinders, np.column_stack([pos[1:4, :2] + rng.normal(0.0, 6.0, (3, 2)),
                                                       np.full(3, 3.0)])])
    return pos, theta, psi, spheres, cylinders


# ------------------------------------------------------------------------------------------ geometry


def test_cylinder_dead_ahead() -> None:
    sonar = Sonar(layers=3, beams=65)  # a level layer and a centre beam
    dist, radius = 40.0, 5.0
    ranges = _scan(sonar, cylinders=np.array([[dist, 0.0, radius]]))
    centre = sonar.beams // 2
    # A vertical wall: the hit lies dist - radius away horizontally, whatever the beam's elevation.
    np.testing.assert_allclose(ranges[:, centre], (dist - radius) / np.cos(sonar.elevations()), atol=1e-6)
    assert ranges[1, centre] == pytest.approx(dist - radius, abs=1e-6)
    # Level layer, every beam: the 2-D ray-circle near root.
    az = sonar.azimuths()
    half_width = math.asin(radius / dist)
    hit = np.abs(az) < half_width
    expected = dist * np.cos(az[hit]) - np.sqrt(radius**2 - (dist * np.sin(az[hit])) ** 2)
    np.testing.assert_allclose(ranges[1, hit], expected, atol=1e-6)
    # Beams whose bearing misses the cylinder see nothing (the seafloor is 172 m away on the lowest).
    assert np.all(np.isinf(ranges[:, np.abs(az) > half_width + 1e-9]))


def test_sphere_at_30_degrees_starboard_hits_only_nearby_beams() -> None:
    sonar = Sonar()
    bearing, dist, radius = math.radians(30.0), 40.0, 3.0
    centre = np.array([dist * math.cos(bearing), dist * math.sin(bearing), 30.0])
    ranges = _scan(sonar, spheres=np.array([[*centre, radius]]))
    dirs = sonar.directions()
    hit = np.isfinite(ranges)
    assert hit.sum() >= 4
    # Only beams whose direction is within the sphere's angular radius of its centre.
    angle = np.arccos(np.clip(dirs @ (centre - AT_30M[0]) / dist, -1.0, 1.0))
    assert np.all(angle[hit] <= math.asin(radius / dist) + 1e-9)
    assert np.all(np.abs(sonar.azimuths()[np.nonzero(hit)[1]] - bearing) < math.radians(5.0))
    # Ranges: near root of |t u - w|^2 = r^2.
    b = dirs[hit] @ (centre - AT_30M[0])
    np.testing.assert_allclose(ranges[hit], b - np.sqrt(b**2 - dist**2 + radius**2), atol=1e-6)
    assert dist - radius <= ranges[hit].min() < dist


def test_seafloor_return_of_a_depressed_layer() -> None:
    sonar = Sonar(fov_vertical=math.radians(60.0))  # layers at -30, -10, 10, 30 deg depression
    altitude = FLOOR - AT_30M[0, 2]
    ranges = _scan(sonar)
    el = sonar.elevations()
    # Every beam of a layer has depression el: the fan's z component is sin(el).
    np.testing.assert_allclose(ranges[3], altitude / math.sin(el[3]), rtol=1e-12)
    assert np.all(np.isinf(ranges[2]))  # 172 m to the floor: beyond range
    assert np.all(np.isinf(ranges[:2]))  # up: the surface gives no return


def test_pitch_tilts_the_fan() -> None:
    sonar = Sonar(layers=3, beams=65)
    altitude = FLOOR - AT_30M[0, 2]
    depression = math.radians(25.0)
    ranges = _scan(sonar, theta=-depression)  # nose down
    assert ranges[1, sonar.beams // 2] == pytest.approx(altitude / math.sin(depression), abs=1e-9)
    # Level-layer beam at azimuth a, pitched down: its down component is sin(depression) cos(a).
    floor = altitude / (math.sin(depression) * np.cos(sonar.azimuths()))
    expected = np.where(floor <= sonar.max_range, floor, np.inf)
    assert np.isinf(expected).any() and np.isfinite(expected).sum() > 10
    np.testing.assert_allclose(ranges[1], expected, rtol=1e-12)
    # Nose up instead: the surface, 71 m away on the centre beam, returns nothing.
    assert np.all(np.isinf(_scan(sonar, theta=depression)[1]))


def test_yaw_rotates_the_fan() -> None:
    sonar = Sonar(layers=3, beams=65)
    east_cylinder = np.array([[0.0, 40.0, 5.0]])
    centre = sonar.beams // 2
    assert _scan(sonar, cylinders=east_cylinder, psi=math.pi / 2)[1, centre] == pytest.approx(35.0, abs=1e-6)
    assert np.all(np.isinf(_scan(sonar, cylinders=east_cylinder, psi=0.0)))  # abeam, outside the fan
    # Heading south-east: the cylinder is 45 deg to port.
    ranges = _scan(sonar, cylinders=east_cylinder, psi=3 * math.pi / 4)
    hit_az = sonar.azimuths()[np.isfinite(ranges[1])]
    assert hit_az.size and np.all(np.abs(hit_az + math.pi / 4) < math.asin(5.0 / 40.0) + 1e-9)


def test_obstacles_out_of_the_water_column_give_no_return() -> None:
    sonar = Sonar(layers=2, beams=65, fov_vertical=math.radians(60.0))  # layers 30 deg up and down
    near_surface = np.array([[0.0, 0.0, 2.0]])
    buoy = np.array([[10.0, 0.0, -2.0, 5.0]])  # floating, 3 m of it under water
    ranges = _scan(sonar, spheres=buoy, position=near_surface)
    centre = sonar.beams // 2
    # Up 30 deg: the geometric hit at t = 5.9 m lies 0.95 m above the surface, in air: no return.
    assert np.isinf(ranges[0, centre])
    # Level and 10 deg up, the beams meet the buoy's underwater part (at 2 m and 0.95 m depth).
    level = Sonar(layers=1, beams=1).directions()
    up10 = np.array([[[math.cos(math.radians(10.0)), 0.0, -math.sin(math.radians(10.0))]]])
    for dirs in (level, up10):
        got = true_ranges(near_surface, LEVEL, LEVEL, dirs, buoy, NO_CYLINDERS, FLOOR, 80.0)
        want = _reference(near_surface, LEVEL, LEVEL, dirs, buoy, NO_CYLINDERS, FLOOR, 80.0)
        assert np.isfinite(got).all()
        np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(ranges, _reference(near_surface, LEVEL, LEVEL, sonar.directions(), buoy,
                                                  NO_CYLINDERS, FLOOR, 80.0)[0], atol=1e-9)


def test_level_beams_at_the_surface_and_on_the_seafloor() -> None:
    sonar = Sonar(layers=3, beams=65)  # a level layer: u_down = 0 exactly
    cylinder = np.array([[40.0, 0.0, 5.0]])
    for depth in (0.0, FLOOR):
        ranges = _scan(sonar, cylinders=cylinder, position=np.array([[0.0, 0.0, depth]]))
        assert ranges[1, sonar.beams // 2] == pytest.approx(35.0, abs=1e-9)
    at_surface = _scan(sonar, cylinders=cylinder, position=np.array([[0.0, 0.0, 0.0]]))
    assert np.all(np.isinf(at_surface[0]))  # up: out of the water at once
    assert np.all(_scan(sonar, position=np.array([[0.0, 0.0, FLOOR]]))[2] == 0.0)  # down: on the floor


def test_a_vehicle_inside_an_obstacle_is_blinded() -> None:
    sonar = Sonar()
    pos = np.array([[0.0, 0.0, 30.0], [100.0, 0.0, 30.0], [-200.0, 0.0, 30.0]])
    spheres = np.array([[1.0, 0.0, 30.0, 2.0]])
    cylinders = np.array([[100.0, 1.0, 2.0]])
    ranges = true_ranges(pos, np.zeros(3), np.zeros(3), sonar.directions(), spheres, cylinders, FLOOR, 80.0)
    assert np.all(ranges[:2] == 0.0)
    assert np.all(np.isinf(ranges[2]))


def test_shapes_and_empty_world() -> None:
    sonar = Sonar(layers=3, beams=7)
    ranges = true_ranges(np.zeros((0, 3)), np.zeros(0), np.zeros(0), sonar.directions(), NO_SPHERES,
                         NO_CYLINDERS, FLOOR, 80.0)
    assert ranges.shape == (0, 3, 7)
    ranges = true_ranges(np.full((2, 3), 30.0), np.zeros(2), np.zeros(2), sonar.directions(), NO_SPHERES,
                         NO_CYLINDERS, FLOOR, 80.0)
    assert ranges.shape == (2, 3, 7) and ranges.dtype == np.float64
    assert np.all(np.isinf(ranges))


# ------------------------------------------------------------------------------- culling, reference


@pytest.mark.parametrize("seed", range(5))
def test_culling_is_lossless(seed: int) -> None:
    pos, theta, psi, spheres, cylinders = _random_world(seed, n_vehicles=8)
    dirs = Sonar().directions()
    culled = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    brute = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0, cull=False)
    np.testing.assert_array_equal(np.isinf(culled), np.isinf(brute))
    np.testing.assert_allclose(culled, brute, rtol=0.0, atol=1e-9)
    assert np.isfinite(culled).mean() > 0.1  # the field is not empty around the vehicles


def _fans() -> list[np.ndarray]:
    """The default fan, a narrow one and one turned 50 deg to starboard (an asymmetric sector)."""
    narrow = Sonar(fov_horizontal=math.radians(20.0), beams=16).directions()
    turned = Sonar().directions() @ np.array([[math.cos(0.87), math.sin(0.87), 0.0],
                                              [-math.sin(0.87), math.cos(0.87), 0.0], [0.0, 0.0, 1.0]])
    return [Sonar().directions(), narrow, turned]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("fan", range(3))
def test_culling_is_lossless_near_contact(seed: int, fan: int) -> None:
    """Vehicles a hair to a few metres off obstacle surfaces, at any pitch: the cull's edge cases."""
    rng = np.random.default_rng(seed)
    m, n = 40, 300
    spheres = np.column_stack([rng.uniform(-40, 40, (m, 2)), rng.uniform(5.0, 55.0, m),
                               rng.uniform(1, 12, m)])
    cylinders = np.column_stack([rng.uniform(-40, 40, (m, 2)), rng.uniform(1, 12, m)])
    which = rng.integers(0, m, n)
    gap = rng.uniform(0.01, 3.0, n)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    pos = spheres[which, :3] + (spheres[which, 3] + gap)[:, None] * direction
    on_cyl = rng.random(n) < 0.3  # some beside cylinders instead
    horiz = direction[:, :2] / np.linalg.norm(direction[:, :2], axis=1, keepdims=True)
    beside = which[on_cyl]
    pos[on_cyl, :2] = cylinders[beside, :2] + (cylinders[beside, 2] + gap[on_cyl])[:, None] * horiz[on_cyl]
    pos[:, 2] = np.clip(pos[:, 2], 0.5, FLOOR - 0.5)
    theta, psi = rng.uniform(-1.5, 1.5, n), rng.uniform(-math.pi, math.pi, n)
    dirs = _fans()[fan]
    culled = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    brute = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0, cull=False)
    np.testing.assert_array_equal(np.isinf(culled), np.isinf(brute))
    np.testing.assert_allclose(culled, brute, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_matches_scalar_reference(seed: int) -> None:
    pos, theta, psi, spheres, cylinders = _random_world(100 + seed, n_vehicles=4)
    dirs = Sonar(layers=4, beams=12, fov_vertical=math.radians(50.0)).directions()
    ranges = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    expected = _reference(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    np.testing.assert_array_equal(np.isinf(ranges), np.isinf(expected))
    np.testing.assert_allclose(ranges, expected, rtol=0.0, atol=1e-6)
    assert np.isfinite(ranges).mean() > 0.1


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("fan", range(4))
def test_matches_brute_force(seed: int, fan: int) -> None:
    """The kernel, culled and not, against :func:`_brute_force` on random worlds."""
    pos, theta, psi, spheres, cylinders = _cross_check_world(seed)
    rear = Sonar().directions() * np.array([-1.0, -1.0, 1.0])  # looking aft: bearings wrap at +-pi
    dirs = [*_fans(), rear][fan]
    max_range = 80.0 if seed % 2 else 50.0
    expected = _brute_force(pos, theta, psi, dirs, spheres, cylinders, FLOOR, max_range)
    for cull in (True, False):
        got = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, max_range, cull=cull)
        assert got.shape == expected.shape and got.dtype == np.float64
        np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-9)
    # The worlds exercise what they should: obstacle returns, not just the floor; blinded vehicles;
    # vehicles with more obstacles in range than the sector cull's threshold.
    no_obstacles = _brute_force(pos, theta, psi, dirs, spheres[:0], cylinders[:0], FLOOR, max_range)
    assert (np.isfinite(expected) & (expected < no_obstacles)).mean() > 0.02
    blinded = np.all(expected == 0.0, axis=(1, 2))
    assert blinded[-2:].all() and blinded[:-2].sum() <= 2  # a random vehicle may start inside one too
    d_sph = np.linalg.norm(pos[:, None, :] - spheres[None, :, :3], axis=-1) - spheres[:, 3]
    d_cyl = np.linalg.norm(pos[:, None, :2] - cylinders[None, :, :2], axis=-1) - cylinders[:, 2]
    in_range = (d_sph <= max_range).sum(axis=1) + (d_cyl <= max_range).sum(axis=1)
    assert (in_range[:-2] >= _SECTOR_CULL_MIN_KEPT).sum() >= 3


def test_matches_scalar_reference_on_the_cross_check_world() -> None:
    """The kernel, culled and not, against the scalar reference on the world of vehicles at the surface,
    on the seafloor, steeply pitched and inside obstacles (up to the reference's 1e-9 m water-column
    tolerance)."""
    pos, theta, psi, spheres, cylinders = _cross_check_world(99)
    dirs = Sonar(layers=3, beams=10, fov_vertical=math.radians(40.0)).directions()
    scalar = _reference(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    for cull in (True, False):
        got = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0, cull=cull)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(scalar))
        np.testing.assert_allclose(got, scalar, rtol=0.0, atol=1e-9)
    assert np.all(scalar[-2:] == 0.0) and np.isfinite(scalar[:-2]).mean() > 0.1  # blinded ones, returns


def test_paper_scenario_along_the_route() -> None:
    """The control loop's case: the paper's 4 vehicles and 8 obstacles, the default fan."""
    from common.scenario import load_scenario  # noqa: PLC0415
    from sim.engine import SimEngine  # noqa: PLC0415

    engine = SimEngine(load_scenario("paper"), navigation_sensors=False)
    sonar = engine.sonar_cfg
    starts = engine.state.eta[:, :3].copy()
    rng = np.random.default_rng(5)
    obstacle_returns = 0
    for north in np.linspace(0.0, 250.0, 11):
        pos = starts + np.array([north, 0.0, 0.0])
        theta, psi = rng.uniform(-0.2, 0.2, 4), rng.uniform(-0.5, 0.5, 4)
        args = (pos, theta, psi, sonar.directions(), engine.spheres, engine.cylinders,
                engine.scenario.world.seafloor_depth, sonar.max_range)
        got, expected = true_ranges(*args), _brute_force(*args)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-9)
        obstacle_returns += int(np.isfinite(got).sum())
    assert obstacle_returns > 1000  # the seafloor is beyond range on every beam at 5 m depth


def test_vehicles_are_independent() -> None:
    pos, theta, psi, spheres, cylinders = _random_world(7)
    dirs = Sonar().directions()
    together = true_ranges(pos, theta, psi, dirs, spheres, cylinders, FLOOR, 80.0)
    for i in range(len(pos)):
        alone = true_ranges(pos[i : i + 1], theta[i : i + 1], psi[i : i + 1], dirs, spheres, cylinders,
                            FLOOR, 80.0)
        np.testing.assert_allclose(together[i], alone[0], rtol=0.0, atol=1e-9)


# ------------------------------------------------------------------------------------------- noise


def test_noise_statistics_and_dropouts() -> None:
    rng = np.random.default_rng(42)
    true = rng.uniform(5.0, 70.0, (50, 4, 500))
    true[:, :, :50] = np.inf
    sigma, p_miss = 0.1, 0.05
    meas = measured_ranges(true, sigma, p_miss, rng, max_range=80.0)
    assert meas.dtype == np.float32 and meas.shape == true.shape
    assert np.all(np.isnan(meas[np.isinf(true)]))
    finite = np.isfinite(true)
    lost = np.isnan(meas[finite])
    assert lost.mean() == pytest.approx(p_miss, abs=0.004)  # binomial sigma ~0.0005
    err = (meas[finite][~lost] - true[finite][~lost]).astype(float)
    assert err.mean() == pytest.approx(0.0, abs=0.002)  # sigma / sqrt(n) ~ 0.0005
    assert err.std() == pytest.approx(sigma, rel=0.02)


def test_noise_matches_the_numpy_formula() -> None:
    """Same stream, same values as clip(true + sigma z, 0, max) with NaN where lost, as float32."""
    true = np.random.default_rng(3).uniform(-1.0, 90.0, (5, 4, 64))
    true[:, :, ::9] = np.inf
    true[0, 0, :3] = [0.0, 80.0, np.nan]
    for max_range in (80.0, np.inf):
        got = measured_ranges(true, 0.5, 0.1, np.random.default_rng(11), max_range=max_range)
        rng = np.random.default_rng(11)
        noisy = np.clip(true + 0.5 * rng.standard_normal(true.shape), 0.0, max_range)
        lost = np.isinf(true) | (rng.random(true.shape) < 0.1)
        expected = np.where(lost, np.nan, noisy).astype(np.float32)
        assert got.dtype == np.float32 and got.shape == true.shape
        np.testing.assert_array_equal(got, expected)


def test_noise_is_clipped_and_deterministic() -> None:
    true = np.array([[[0.01, 79.99, np.inf, 40.0]]])
    meas = measured_ranges(np.repeat(true, 2000, axis=0), 1.0, 0.0, np.random.default_rng(1), max_range=80.0)
    assert np.nanmin(meas) == 0.0 and np.nanmax(meas) == np.float32(80.0)
    assert np.all(np.isnan(meas[:, 0, 2])) and not np.isnan(meas[:, 0, [0, 1, 3]]).any()
    again = measured_ranges(np.repeat(true, 2000, axis=0), 1.0, 0.0, np.random.default_rng(1), max_range=80.0)
    np.testing.assert_array_equal(meas, again)
