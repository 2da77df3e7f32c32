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

import numpy as np
from numpy.typing import NDArray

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


Trig = tuple[FloatArray, FloatArray, FloatArray, FloatArray]


def attitude_trig(eta: FloatArray) -> Trig:
    """``(cos theta, sin theta, cos psi, sin psi)``, each (N,): computed once per model evaluation."""
    th, psi = eta[:, 3], eta[:, 4]
    return np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)


def kinematics(eta: FloatArray, nu: FloatArray, trig: Trig | None = None) -> FloatArray:
    """Time derivative of ``eta`` for zero roll: ``eta' = J(eta) nu`` (paper eq. 1, Fossen eq. 2.53).

    Parameters
    ----------
    eta, nu : (N, 5) arrays
    trig : optional :func:`attitude_trig` of ``eta``, to share it with the other terms

    Returns
    -------
    (N, 5) array ``[x', y', z', theta', psi']`` in m/s and rad/s.
    """
    u, v, w, q, r = nu.T
    cth, sth, cps, sps = trig or attitude_trig(eta)
    h = cth * u + sth * w  # horizontal speed along the heading
    out = np.empty_like(nu)
    out[:, 0] = cps * h - sps * v
    out[:, 1] = sps * h + cps * v
    out[:, 2] = -sth * u + cth * w
    out[:, 3] = q
    out[:, 4] = r / cth
    return out


def ned_to_body(theta: FloatArray, psi: FloatArray, vec_ned: FloatArray) -> FloatArray:
    """Rotate NED vectors (N, 3) into the body frame of vehicles with pitch ``theta`` and yaw ``psi`` (N,)."""
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)
    n, e, d = vec_ned.T
    h = cps * n + sps * e  # along-heading horizontal component
    out = np.empty_like(vec_ned)
    out[:, 0] = cth * h - sth * d
    out[:, 1] = -sps * n + cps * e
    out[:, 2] = sth * h + cth * d
    return out


def body_to_ned(theta: FloatArray, psi: FloatArray, vec_body: FloatArray) -> FloatArray:
    """Rotate body-frame vectors (N, 3) into NED; the inverse of :func:`ned_to_body`."""
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)
    x, y, z = vec_body.T
    h = cth * x + sth * z
    out = np.empty_like(vec_body)
    out[:, 0] = cps * h - sps * y
    out[:, 1] = sps * h + cps * y
    out[:, 2] = -sth * x + cth * z
    return out


def coriolis_force(p: VehicleParams, nu_r: FloatArray) -> FloatArray:
    """``C(nu_r) nu_r`` (N, 5): rigid-body plus added-mass Coriolis and centripetal forces.

    Fossen 2021 Theorem 3.2 / eq. (6.43): with ``a = M11 nu1 + M12 nu2`` and ``b = M21 nu1 + M22 nu2``,
    ``C(nu) nu = [nu2 x a, nu1 x a + nu2 x b]``. Built from the 6-DOF ``M`` with ``p = 0``; the roll
    component is carried by the roll stabilisation and dropped. ``nu^T C(nu) nu = 0`` (it does no work).
    """
    u, v, w, q, r = nu_r.T
    # m6 = M6 nu6 with nu6 = [u, v, w, 0, q, r]: one product with the 5 used columns.
    m6 = nu_r @ p.M6[:, DOF5].T
    a1, a2, a3, b1 = m6[:, 0], m6[:, 1], m6[:, 2], m6[:, 3]
    out = np.empty_like(nu_r)
    # nu2 = (0, q, r): nu2 x a
    out[:, 0] = q * a3 - r * a2
    out[:, 1] = r * a1
    out[:, 2] = -q * a1
    # (nu1 x a + nu2 x b), rows for q and r (the p row is dropped)
    out[:, 3] = (w * a1 - u * a3) + (r * b1)
    out[:, 4] = (u * a2 - v * a1) + (-q * b1)
    return out


def damping_force(p: VehicleParams, nu_r: FloatArray) -> FloatArray:
    """``D(nu_r) nu_r`` (N, 5): linear plus quadratic diagonal damping, always dissipative."""
    return (p.D_lin + p.D_quad * np.abs(nu_r)) * nu_r


def restoring_force(p: VehicleParams, eta: FloatArray, trig: Trig | None = None) -> FloatArray:
    """``g(eta)`` (N, 5) for zero roll, Fossen 2021 eq. (4.6).

    ``W - B < 0`` (positively buoyant) pushes the vehicle up; ``z_g W - z_b B > 0`` rights the pitch.
    """
    W, B = p.weight, p.buoyancy
    xg, _, zg = p.r_g
    xb, _, zb = p.r_b
    cth, sth, _, _ = trig or attitude_trig(eta)
    out = np.zeros_like(eta)
    out[:, 0] = (W - B) * sth
    out[:, 2] = -(W - B) * cth
    out[:, 3] = (zg * W - zb * B) * sth + (xg * W - xb * B) * cth
    return out


def current_in_body(eta: FloatArray, current_ned: FloatArray) -> FloatArray:
    """Body-frame velocity ``nu_c`` (N, 5) of a NED current (3,) or (N, 3); angular part zero."""
    cur = np.broadcast_to(current_ned, (eta.shape[0], 3))
    out = np.zeros((eta.shape[0], 5))
    out[:, :3] = ned_to_body(eta[:, 3], eta[:, 4], cur)
    return out


def hydrodynamic_forces(p: VehicleParams, eta: FloatArray, nu_r: FloatArray,
                        trig: Trig | None = None) -> FloatArray:
    """``C(nu_r) nu_r + D(nu_r) nu_r + g(eta)`` (N, 5): everything but inertia and thrust."""
    return coriolis_force(p, nu_r) + damping_force(p, nu_r) + restoring_force(p, eta, trig)


def accelerations(
    p: VehicleParams, eta: FloatArray, nu: FloatArray, tau: FloatArray, current_ned: FloatArray,
    trig: Trig | None = None,
) -> FloatArray:
    """``nu'`` (N, 5) from eq. (1) with the current entering through the relative velocity.

    For a constant, irrotational NED current ``v_c``, ``nu_c = R^T v_c`` changes only through the
    rotation of the body: ``nu_c' = -omega x nu_c`` with ``omega = (0, q, r)``. So
    ``nu' = M^-1 (tau - C nu_r - D nu_r - g) - omega x nu_c``.
    """
    trig = trig or attitude_trig(eta)
    if not np.any(current_ned):
        return (tau - hydrodynamic_forces(p, eta, nu, trig)) @ p.M_inv.T
    nu_c = current_in_body(eta, current_ned)
    nu_r = nu - nu_c
    nu_r_dot = (tau - hydrodynamic_forces(p, eta, nu_r, trig)) @ p.M_inv.T
    q, r = nu[:, 3], nu[:, 4]
    cu, cv, cw = nu_c[:, 0], nu_c[:, 1], nu_c[:, 2]
    nu_r_dot[:, 0] -= q * cw - r * cv
    nu_r_dot[:, 1] -= r * cu
    nu_r_dot[:, 2] -= -q * cu
    return nu_r_dot


def state_derivative(
    p: VehicleParams, eta: FloatArray, nu: FloatArray, tau: FloatArray, current_ned: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``(eta', nu')`` of eq. (1) for all vehicles, sharing one evaluation of the attitude trig."""
    trig = attitude_trig(eta)
    return kinematics(eta, nu, trig), accelerations(p, eta, nu, tau, current_ned, trig)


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
