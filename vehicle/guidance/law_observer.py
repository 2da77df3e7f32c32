"""Stage 0 of the law (Shoal's, not the paper's): the observer of the water current.

The vehicle measures its velocity over ground, never the water's. With the right current the model
of eq. (1) predicts the last tick's acceleration exactly; a wrong one changes the drag through the
water and so the acceleration. The mismatch, rotated to NED, steers the estimate (a disturbance
observer) with gain ``CURRENT_GAIN``, bounded by ``CURRENT_MAX``. The paper's law assumes still
water; the estimate feeds the heading (the bow into the current) and the linearisation's drag.
"""

from __future__ import annotations

import math

from common.auv_model import FloatArray, ModelCoefficients, derivative_1
from common.kernel import stage

CURRENT_GAIN = 0.5  # s, gain of the current observer (error time constant ~ M / (D CURRENT_GAIN))
CURRENT_MAX = 1.5  # m/s, bound of the current estimate


@stage
def observe_current_1(model: ModelCoefficients, dt: float, eta: FloatArray, nu: FloatArray,
                      prev_eta: FloatArray, prev_nu: FloatArray, prev_tau: FloatArray,
                      current: FloatArray, current_ned: FloatArray, work: FloatArray) -> None:
    """One observer step of one vehicle: ``current`` (2,) NED m/s updated in place.

    Parameters
    ----------
    model : the controller's model copy
    dt : s, the control period
    eta, nu : (5,) the state now (see :mod:`common.auv_model`)
    prev_eta, prev_nu, prev_tau : (5,) the state and the saturated thrust of the last tick
    current : (2,) the estimate (north, east), NED m/s
    current_ned, work : scratch (3,) and (3, 5), overwritten (the law allocates them once a tick)
    """
    eta_dot, acc0, acc1 = work[0], work[1], work[2]
    cur3 = current_ned
    cur3[0], cur3[1], cur3[2] = current[0], current[1], 0.0
    # The prediction averages the model at both ends of the tick, with the thrust applied.
    derivative_1(model, prev_eta, prev_nu, prev_tau, cur3, eta_dot, acc0)
    derivative_1(model, eta, nu, prev_tau, cur3, eta_dot, acc1)
    ex = (nu[0] - prev_nu[0]) / dt - 0.5 * (acc0[0] + acc1[0])
    ey = (nu[1] - prev_nu[1]) / dt - 0.5 * (acc0[1] + acc1[1])
    ez = (nu[2] - prev_nu[2]) / dt - 0.5 * (acc0[2] + acc1[2])
    cth, sth = math.cos(eta[3]), math.sin(eta[3])
    cps, sps = math.cos(eta[4]), math.sin(eta[4])
    h = cth * ex + sth * ez
    current[0] += CURRENT_GAIN * dt * (cps * h - sps * ey)
    current[1] += CURRENT_GAIN * dt * (sps * h + cps * ey)
    norm = math.hypot(current[0], current[1])
    scale = min(1.0, CURRENT_MAX / max(norm, 1e-9))
    current[0] *= scale
    current[1] *= scale
