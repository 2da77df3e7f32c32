"""5-DOF AUV model of the paper's eq. (1), in Fossen notation, vectorised over N vehicles.

The plant (``sim``) integrates these equations with the true parameters; the autopilot (``vehicle``)
inverts them with its own copy (feedback linearisation, eqs. 11-16), so both import this module and
nothing else of each other.

State, per vehicle (rows of arrays of shape (N, 5)):

* ``eta = [x, y, z, theta, psi]`` -- NED position (m) and pitch, yaw (rad); roll is held at zero.
* ``nu  = [u, v, w, q, r]``       -- body-frame velocity over ground (m/s) and pitch, yaw rates (rad/s).
* ``tau = [X, Y, Z, M, N]``       -- body forces (N) and moments (N m).

Kinetics (Fossen 2021, eq. 10.xx with an irrotational constant current, Property 10.1)::

    M nu_r' + C(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau,      nu_r = nu - nu_c

with ``M = M_RB + M_A`` (sec. 3.3 and 6.3), ``C`` the rigid-body plus added-mass Coriolis-centripetal
matrix built from ``M`` (Theorem 3.2 / eq. 6.43), ``D`` linear plus quadratic diagonal damping (sec. 6.4)
and ``g`` the restoring forces of sec. 4.1. The 5-DOF matrices are the 6-DOF ones with the roll row and
column removed, roll rate ``p = 0`` (the paper's assumption: roll is passively or actively stabilised).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.kernel import kernel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int_]
BoolArray = NDArray[np.bool_]

#: Index of the 5 DOFs inside Fossen's 6-DOF ordering [u, v, w, p, q, r].
DOF5 = (0, 1, 2, 4, 5)

DEFAULT_PARAMS_FILE = Path(__file__).with_name("remus100.toml")


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one vehicle class; see ``remus100.toml`` for units and sources."""

    name: str
    mass: float
    weight: float
    buoyancy: float
    r_g: tuple[float, float, float]
    r_b: tuple[float, float, float]
    inertia: tuple[float, float, float]
    length: float
    diameter: float
    hull_radius: float
    added_mass: dict[str, float]
    quadratic_damping: tuple[float, float, float, float, float]
    linear_time_constants: dict[str, float]
    tau_max: tuple[float, float, float, float, float]
    rho: float = 1026.0
    g: float = 9.81
    # Derived matrices, filled in __post_init__ (frozen dataclass: set through object.__setattr__).
    M6: FloatArray = field(init=False, repr=False, compare=False)
    M: FloatArray = field(init=False, repr=False, compare=False)
    M_inv: FloatArray = field(init=False, repr=False, compare=False)
    D_lin: FloatArray = field(init=False, repr=False, compare=False)
    D_quad: FloatArray = field(init=False, repr=False, compare=False)
    coefficients: ModelCoefficients = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.mass
        xg, yg, zg = self.r_g
        Ixx, Iyy, Izz = self.inertia
        a = self.added_mass
        # M_RB, Fossen 2021 eq. (3.44), 6-DOF, CG at r_g, principal axes at CG ~ CB.
        S_rg = np.array([[0.0, -zg, yg], [zg, 0.0, -xg], [-yg, xg, 0.0]])
        M_rb = np.zeros((6, 6))
        M_rb[:3, :3] = m * np.eye(3)
        M_rb[:3, 3:] = -m * S_rg
        M_rb[3:, :3] = m * S_rg
        M_rb[3:, 3:] = np.diag([Ixx, Iyy, Izz]) - m * S_rg @ S_rg
        # M_A, Fossen 2021 eq. (6.27), slender-body symmetric terms of [P01 Tab. 4.3].
        M_a = np.zeros((6, 6))
        M_a[0, 0] = -a["X_udot"]
        M_a[1, 1] = -a["Y_vdot"]
        M_a[1, 5] = -a["Y_rdot"]
        M_a[2, 2] = -a["Z_wdot"]
        M_a[2, 4] = -a["Z_qdot"]
        M_a[4, 2] = -a["M_wdot"]
        M_a[4, 4] = -a["M_qdot"]
        M_a[5, 1] = -a["N_vdot"]
        M_a[5, 5] = -a["N_rdot"]
        M6 = M_rb + M_a
        M6 = 0.5 * (M6 + M6.T)  # Y_rdot = N_vdot etc.: symmetric up to rounding in the sources
        M5 = M6[np.ix_(DOF5, DOF5)]
        # Linear damping from time constants (remus100.py convention, Fossen 2021 sec. 6.4).
        tc = self.linear_time_constants
        m_pitch = M5[3, 3]
        w_pitch = np.sqrt(max(zg * self.weight, 1e-9) / m_pitch)
        d_lin = np.array(
            [
                M5[0, 0] / tc["T_surge"],
                M5[1, 1] / tc["T_sway"],
                M5[2, 2] / tc["T_heave"],
                2.0 * tc["zeta_pitch"] * w_pitch * m_pitch,
                M5[4, 4] / tc["T_yaw"],
            ]
        )
        object.__setattr__(self, "M6", M6)
        object.__setattr__(self, "M", M5)
        object.__setattr__(self, "M_inv", np.linalg.inv(M5))
        object.__setattr__(self, "D_lin", d_lin)
        object.__setattr__(self, "D_quad", -np.asarray(self.quadratic_damping, dtype=float))
        object.__setattr__(self, "coefficients", _coefficients(self))

    @classmethod
    def from_toml(cls, path: Path = DEFAULT_PARAMS_FILE) -> VehicleParams:
        """Load a parameter file laid out like ``remus100.toml``."""
        with open(path, "rb") as f:
            d = tomllib.load(f)
        rb, qd = d["rigid_body"], d["quadratic_damping"]
        env = d.get("environment", {})
        return cls(
            name=d.get("name", path.stem),
            mass=float(rb["mass"]),
            weight=float(rb["weight"]),
            buoyancy=float(rb["buoyancy"]),
            r_g=tuple(float(x) for x in rb["r_g"]),  # type: ignore[arg-type]
            r_b=tuple(float(x) for x in rb["r_b"]),  # type: ignore[arg-type]
            inertia=(float(rb["I_xx"]), float(rb["I_yy"]), float(rb["I_zz"])),
            length=float(rb["length"]),
            diameter=float(rb["diameter"]),
            hull_radius=float(rb["hull_radius"]),
            added_mass={k: float(v) for k, v in d["added_mass"].items()},
            quadratic_damping=(
                float(qd["X_uu"]),
                float(qd["Y_vv"]),
                float(qd["Z_ww"]),
                float(qd["M_qq"]),
                float(qd["N_rr"]),
            ),
            linear_time_constants={k: float(v) for k, v in d["linear_damping"].items()},
            tau_max=tuple(float(x) for x in d["actuators"]["tau_max"]),  # type: ignore[arg-type]
            rho=float(env.get("rho", 1026.0)),
            g=float(env.get("g", 9.81)),
        )

    def scaled(self, hydrodynamic_factor: float) -> VehicleParams:
        """A copy with added mass and quadratic damping scaled: a controller's model mismatch."""
        f = hydrodynamic_factor
        return replace(
            self,
            added_mass={k: v * f for k, v in self.added_mass.items()},
            quadratic_damping=tuple(x * f for x in self.quadratic_damping),  # type: ignore[arg-type]
        )


class ModelCoefficients(NamedTuple):
    """The constants of eq. (1) the compiled model needs, from :attr:`VehicleParams.coefficients`.

    Attributes
    ----------
    M6_cols : (6, 5) array
        ``M6[:, DOF5]``: the 6-DOF mass matrix without its roll column (``p = 0``), kg and kg m.
    M : (5, 5) array
        5-DOF mass matrix ``M_RB + M_A``.
    M_inv : (5, 5) array
    D_lin, D_quad : (5,) arrays
        Linear (N s/m, N m s) and quadratic (N s^2/m^2, N m s^2) damping, both positive.
    restoring : (3,) array
        ``[W - B, z_g W - z_b B, x_g W - x_b B]``, N and N m (Fossen 2021 eq. 4.6).
    """

    M6_cols: FloatArray
    M: FloatArray
    M_inv: FloatArray
    D_lin: FloatArray
    D_quad: FloatArray
    restoring: FloatArray


def _coefficients(p: VehicleParams) -> ModelCoefficients:
    W, B = p.weight, p.buoyancy
    xg, _, zg = p.r_g
    xb, _, zb = p.r_b
    return ModelCoefficients(np.ascontiguousarray(p.M6[:, DOF5]), p.M, p.M_inv, p.D_lin, p.D_quad,
                             np.array([W - B, zg * W - zb * B, xg * W - xb * B]))


# ------------------------------------------------------------------------------------------------------
# The model, one vehicle at a time (scalar kernels, inlined by numba into the array kernels below).


@kernel
def body_to_ned_1(cth: float, sth: float, cps: float, sps: float,
                   x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R v`` with ``R = R_z(psi) R_y(theta)`` (zero roll), Fossen 2021 eq. (2.18)."""
    h = cth * x + sth * z
    return cps * h - sps * y, sps * h + cps * y, -sth * x + cth * z


@kernel
def ned_to_body_1(cth: float, sth: float, cps: float, sps: float,
                   n: float, e: float, d: float) -> tuple[float, float, float]:
    """``R^T v``, the inverse of :func:`body_to_ned_1`."""
    h = cps * n + sps * e  # along-heading horizontal component
    return cth * h - sth * d, -sps * n + cps * e, sth * h + cth * d


@kernel
def hydrodynamic_1(c: ModelCoefficients, cth: float, sth: float, nu_r: FloatArray, out: FloatArray) -> None:
    """``out = C(nu_r) nu_r + D(nu_r) nu_r + g(eta)`` (5,) of one vehicle of pitch cosine and sine
    ``cth``, ``sth``; see :func:`coriolis_force`, :func:`damping_force` and :func:`restoring_force`.
    ``out`` may be the same array as ``nu_r``."""
    u, v, w, q, r = nu_r[0], nu_r[1], nu_r[2], nu_r[3], nu_r[4]
    # m6 = M6 nu6, nu6 = [u, v, w, 0, q, r]: a = m6[:3] (linear), b1 = m6[3] (roll row).
    M = c.M6_cols
    a1 = M[0, 0] * u + M[0, 1] * v + M[0, 2] * w + M[0, 3] * q + M[0, 4] * r
    a2 = M[1, 0] * u + M[1, 1] * v + M[1, 2] * w + M[1, 3] * q + M[1, 4] * r
    a3 = M[2, 0] * u + M[2, 1] * v + M[2, 2] * w + M[2, 3] * q + M[2, 4] * r
    b1 = M[3, 0] * u + M[3, 1] * v + M[3, 2] * w + M[3, 3] * q + M[3, 4] * r
    wb, zb, xb = c.restoring[0], c.restoring[1], c.restoring[2]
    dl, dq = c.D_lin, c.D_quad
    # Locals only from here on: ``out`` may be ``nu_r`` itself.
    out[0] = q * a3 - r * a2 + wb * sth + (dl[0] + dq[0] * abs(u)) * u
    out[1] = r * a1 + (dl[1] + dq[1] * abs(v)) * v
    out[2] = -q * a1 - wb * cth + (dl[2] + dq[2] * abs(w)) * w
    out[3] = (w * a1 - u * a3) + r * b1 + zb * sth + xb * cth + (dl[3] + dq[3] * abs(q)) * q
    out[4] = (u * a2 - v * a1) - q * b1 + (dl[4] + dq[4] * abs(r)) * r


@kernel
def derivative_1(c: ModelCoefficients, eta: FloatArray, nu: FloatArray, tau: FloatArray,
                 current_ned: FloatArray, eta_dot: FloatArray, nu_dot: FloatArray) -> None:
    """Eq. (1) for one vehicle: ``eta' = J(eta) nu`` and ``nu'`` into ``eta_dot``, ``nu_dot`` (5,).

    A compiled building block for the plant's integrator; :func:`state_derivative` is the array form.
    ``eta``, ``nu``, ``tau`` (5,), ``current_ned`` (3,).
    """
    cth, sth = np.cos(eta[3]), np.sin(eta[3])
    cps, sps = np.cos(eta[4]), np.sin(eta[4])
    eta_dot[0], eta_dot[1], eta_dot[2] = body_to_ned_1(cth, sth, cps, sps, nu[0], nu[1], nu[2])
    eta_dot[3] = nu[3]
    eta_dot[4] = nu[4] / cth
    cu, cv, cw = ned_to_body_1(cth, sth, cps, sps, current_ned[0], current_ned[1], current_ned[2])
    q, r = nu[3], nu[4]
    # nu_dot holds nu_r, then the hydrodynamic forces (no scratch arrays in the plant's inner loop).
    nu_dot[0], nu_dot[1], nu_dot[2], nu_dot[3], nu_dot[4] = nu[0] - cu, nu[1] - cv, nu[2] - cw, q, r
    hydrodynamic_1(c, cth, sth, nu_dot, nu_dot)
    f0, f1, f2 = tau[0] - nu_dot[0], tau[1] - nu_dot[1], tau[2] - nu_dot[2]
    f3, f4 = tau[3] - nu_dot[3], tau[4] - nu_dot[4]
    m = c.M_inv
    for j in range(5):
        nu_dot[j] = m[j, 0] * f0 + m[j, 1] * f1 + m[j, 2] * f2 + m[j, 3] * f3 + m[j, 4] * f4
    nu_dot[0] -= q * cw - r * cv  # nu' = nu_r' - omega x nu_c
    nu_dot[1] -= r * cu
    nu_dot[2] += q * cu


@kernel
def _state_derivative(c: ModelCoefficients, eta: FloatArray, nu: FloatArray, tau: FloatArray,
                      current_ned: FloatArray, eta_dot: FloatArray, nu_dot: FloatArray) -> None:
    for i in range(eta.shape[0]):
        derivative_1(c, eta[i], nu[i], tau[i], current_ned[i], eta_dot[i], nu_dot[i])


@kernel
def _kinematics(eta: FloatArray, nu: FloatArray, out: FloatArray) -> None:
    """:func:`kinematics` into ``out`` (N, 5)."""
    for i in range(eta.shape[0]):
        cth, sth = np.cos(eta[i, 3]), np.sin(eta[i, 3])
        cps, sps = np.cos(eta[i, 4]), np.sin(eta[i, 4])
        out[i, 0], out[i, 1], out[i, 2] = body_to_ned_1(cth, sth, cps, sps, nu[i, 0], nu[i, 1], nu[i, 2])
        out[i, 3] = nu[i, 3]
        out[i, 4] = nu[i, 4] / cth


@kernel
def _rotate(theta: FloatArray, psi: FloatArray, vec: FloatArray, inverse: bool) -> FloatArray:
    out = np.empty_like(vec)
    for i in range(vec.shape[0]):
        cth, sth, cps, sps = np.cos(theta[i]), np.sin(theta[i]), np.cos(psi[i]), np.sin(psi[i])
        x, y, z = vec[i, 0], vec[i, 1], vec[i, 2]
        if inverse:
            out[i, 0], out[i, 1], out[i, 2] = ned_to_body_1(cth, sth, cps, sps, x, y, z)
        else:
            out[i, 0], out[i, 1], out[i, 2] = body_to_ned_1(cth, sth, cps, sps, x, y, z)
    return out


@kernel
def _hydrodynamic(c: ModelCoefficients, eta: FloatArray, nu_r: FloatArray) -> FloatArray:
    out = np.empty_like(nu_r)
    for i in range(eta.shape[0]):
        hydrodynamic_1(c, np.cos(eta[i, 3]), np.sin(eta[i, 3]), nu_r[i], out[i])
    return out


# ------------------------------------------------------------------------------------------------------
# Array API: (N, ...) arrays in, new arrays out.


def _rows(a: FloatArray) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)


def kinematics(eta: FloatArray, nu: FloatArray) -> FloatArray:
    """Time derivative of ``eta`` for zero roll: ``eta' = J(eta) nu`` (paper eq. 1, Fossen eq. 2.53).

    Parameters
    ----------
    eta, nu : (N, 5) arrays

    Returns
    -------
    (N, 5) array ``[x', y', z', theta', psi']`` in m/s and rad/s.
    """
    out = np.empty((eta.shape[0], 5))
    _kinematics(_rows(eta), _rows(nu), out)
    return out


def ned_to_body(theta: FloatArray, psi: FloatArray, vec_ned: FloatArray) -> FloatArray:
    """Rotate NED vectors (N, 3) into the body frame of vehicles with pitch ``theta`` and yaw ``psi`` (N,)."""
    return _rotate(_rows(theta), _rows(psi), _rows(vec_ned), True)  # type: ignore[no-any-return]


def body_to_ned(theta: FloatArray, psi: FloatArray, vec_body: FloatArray) -> FloatArray:
    """Rotate body-frame vectors (N, 3) into NED; the inverse of :func:`ned_to_body`."""
    return _rotate(_rows(theta), _rows(psi), _rows(vec_body), False)  # type: ignore[no-any-return]


def coriolis_force(p: VehicleParams, nu_r: FloatArray) -> FloatArray:
    """``C(nu_r) nu_r`` (N, 5): rigid-body plus added-mass Coriolis and centripetal forces.

    Fossen 2021 Theorem 3.2 / eq. (6.43): with ``a = M11 nu1 + M12 nu2`` and ``b = M21 nu1 + M22 nu2``,
    ``C(nu) nu = [nu2 x a, nu1 x a + nu2 x b]``. Built from the 6-DOF ``M`` with ``p = 0``; the roll
    component is carried by the roll stabilisation and dropped. ``nu^T C(nu) nu = 0`` (it does no work).
    Computed as the level hydrodynamic forces less damping and restoring (one kernel holds eq. 1).
    """
    level = np.zeros((nu_r.shape[0], 5))
    return hydrodynamic_forces(p, level, nu_r) - damping_force(p, nu_r) - restoring_force(p, level)


def damping_force(p: VehicleParams, nu_r: FloatArray) -> FloatArray:
    """``D(nu_r) nu_r`` (N, 5): linear plus quadratic diagonal damping, always dissipative."""
    return (p.D_lin + p.D_quad * np.abs(nu_r)) * nu_r


def restoring_force(p: VehicleParams, eta: FloatArray) -> FloatArray:
    """``g(eta)`` (N, 5) for zero roll, Fossen 2021 eq. (4.6): the hydrodynamic forces at rest.

    ``W - B < 0`` (positively buoyant) pushes the vehicle up; ``z_g W - z_b B > 0`` rights the pitch.
    """
    return hydrodynamic_forces(p, eta, np.zeros((eta.shape[0], 5)))


def hydrodynamic_forces(p: VehicleParams, eta: FloatArray, nu_r: FloatArray) -> FloatArray:
    """``C(nu_r) nu_r + D(nu_r) nu_r + g(eta)`` (N, 5): everything but inertia and thrust."""
    return _hydrodynamic(p.coefficients, _rows(eta), _rows(nu_r))  # type: ignore[no-any-return]


def state_derivative(
    p: VehicleParams, eta: FloatArray, nu: FloatArray, tau: FloatArray, current_ned: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``(eta', nu')`` (N, 5) each of eq. (1) for all vehicles; see :func:`accelerations`."""
    n = eta.shape[0]
    eta_dot, nu_dot = np.empty((n, 5)), np.empty((n, 5))
    cur = np.ascontiguousarray(np.broadcast_to(np.asarray(current_ned, dtype=np.float64), (n, 3)))
    _state_derivative(p.coefficients, _rows(eta), _rows(nu), _rows(tau), cur, eta_dot, nu_dot)
    return eta_dot, nu_dot


def accelerations(
    p: VehicleParams, eta: FloatArray, nu: FloatArray, tau: FloatArray, current_ned: FloatArray,
) -> FloatArray:
    """``nu'`` (N, 5) from eq. (1) with the current entering through the relative velocity.

    For a constant, irrotational NED current ``v_c`` (3,) or (N, 3), ``nu_c = R^T v_c`` changes only
    through the rotation of the body: ``nu_c' = -omega x nu_c`` with ``omega = (0, q, r)``. So
    ``nu' = M^-1 (tau - C nu_r - D nu_r - g) - omega x nu_c``.
    """
    return state_derivative(p, eta, nu, tau, current_ned)[1]


def mechanical_energy(p: VehicleParams, eta: FloatArray, nu: FloatArray) -> FloatArray:
    """Kinetic plus restoring potential energy (N,), J; non-increasing without thrust and current.

    ``E = 1/2 nu^T M nu + (B - W) z - (z_g W - z_b B) cos(theta) + (x_g W - x_b B) sin(theta)``; its
    potential part is the integral of ``g(eta)``, so ``E' = -nu^T D(nu) nu`` when ``tau = 0``.
    """
    W, B = p.weight, p.buoyancy
    xg, _, zg = p.r_g
    xb, _, zb = p.r_b
    kinetic = 0.5 * np.einsum("ni,ij,nj->n", nu, p.M, nu)
    potential = (
        (B - W) * eta[:, 2]
        - (zg * W - zb * B) * np.cos(eta[:, 3])
        + (xg * W - xb * B) * np.sin(eta[:, 3])
    )
    return kinetic + potential
