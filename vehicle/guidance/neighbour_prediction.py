"""Each neighbour's state at this tick, predicted from the last message heard of it, and aged out.

Over an acoustic link a neighbour is heard once a TDMA cycle (seconds), some ticks after it spoke
(:mod:`common.acoustic`). The consensus (eq. 33) compares this vehicle's state with its neighbours'
at the same instant; a message ``a`` ticks old puts the neighbour ``a`` ticks behind where it is, and
the consensus would pull the formation back along its own track by ``a dt v``.

The prediction is **constant velocity**: ``p = p_msg + v_msg (a - 1) dt``, ``v = v_msg``, where
``a = k - k_msg`` is the message's age at tick ``k``. Why this model:

* it needs only what the message carries (the sender's estimated position and NED velocity), not
  the sender's law, its map or its neighbours, which the receiver does not have;
* the law bounds how fast the velocity can change: the horizontal command is capped at
  ``accel_max`` (0.4 m/s^2) and is, away from obstacles, a slow consensus correction, so the error of
  the extrapolation over a horizon ``h`` is at most ``accel_max h^2 / 2`` and in cruise far less;
  a turning model (constant turn rate) would need the heading rate, which the message lacks, and
  a second-order model amplifies the velocity estimate's noise by ``h / dt``;
* past the ``[comms] timeout`` the error bound no longer holds and the neighbour is dropped (it
  leaves the consensus graph until heard again), as a dead vehicle is.

The ``- 1``: the exchange between the vehicles and the simulator takes one tick by construction
(step ``k``'s states travel with the bundles of ``k + 1``), and the paper's law is flown with that one
tick everywhere, in the lab and the process stack; the prediction covers what the medium adds on top.
It is applied on the acoustic medium (``[comms] medium``). On the ideal one every message is one tick
old, where the prediction is the identity, and the callers leave its rare older stand-ins (a silent
neighbour, the realtime clock) as they always were, so the paper's figures stay the paper's.

A neighbour is known at tick ``k`` when its latest message heard is at most ``timeout`` old and no
later message of it is known to have been lost (:func:`common.acoustic.message_lost`: a broadcast
loss every receiver draws from the shared hash, and so detects).
"""

from __future__ import annotations

from common.auv_model import BoolArray, FloatArray, IntArray

#: ``msg_step`` / ``lost_step`` of a neighbour never heard (or never lost).
NEVER = -1


def neighbour_known(msg_step: IntArray, lost_step: IntArray, step: int, stale_steps: int) -> BoolArray:
    """Which neighbours stand in the fleet view at tick ``step``.

    Parameters
    ----------
    msg_step : (..., N) tick of each neighbour's latest message heard, ``NEVER`` if none
    lost_step : (..., N) tick of its latest message known lost, ``NEVER`` if none
    step : the tick the view is for
    stale_steps : ``[comms] timeout`` in ticks: a message older than ``step - 1 - stale_steps`` is out

    Returns
    -------
    (..., N) bool
    """
    return (msg_step >= 0) & (msg_step > lost_step) & (step - 1 - msg_step <= stale_steps)


def predict_positions(position: FloatArray, velocity: FloatArray, msg_step: IntArray, step: int,
                      dt: float) -> FloatArray:
    """The neighbours' positions at tick ``step``, extrapolated at constant velocity.

    Parameters
    ----------
    position : (..., N, 3) NED m, each neighbour's position in its latest message
    velocity : (..., N, 3) NED m/s, its velocity in that message
    msg_step : (..., N) tick of that message
    step : the tick predicted for
    dt : s, one control tick

    Returns
    -------
    (..., N, 3) NED m: a new array; rows one tick old (or unheard) are the message's position as is.
    """
    out = position.copy()
    ahead = step - 1 - msg_step  # ticks the medium added to the exchange's one
    late = (ahead > 0) & (msg_step >= 0)
    if late.any():
        out[late] = position[late] + velocity[late] * (ahead[late] * dt)[:, None]
    return out
