"""Many cycles of the simulated arm's free-space dynamics in one call.

Out of contact the impedance dynamics of :mod:`drivers.sim.arm` are linear and
decoupled per axis. Semi-implicit Euler with gains ``a = K dt / M`` and
``b = D dt / M`` (per axis, setpoint ``u``)::

    v[n+1] = (1 - b) v[n] + a (u[n+1] - x[n])
    x[n+1] = x[n] + dt v[n+1]

eliminates to a second-order recurrence on the positions alone, with
``c = a dt``::

    x[n+1] = (2 - b - c) x[n] - (1 - b) x[n-1] + c u[n+1],     x[-1] = x[0] - dt v[0]

which :func:`scipy.signal.lfilter` runs in compiled code, and the velocities are
the positions' differences over ``dt``. A move between two vertices is some
hundreds of cycles: stepped one by one in Python, each costs about 15 us, coasted,
well under 1 us. The results agree with the stepped integrator to rounding
(positions relative to the start, ~1e-15 m).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

# (axes, numerator, denominator) of the position recurrence, one entry per group of axes with equal gains.
CoastGroups = list[tuple[np.ndarray, np.ndarray, np.ndarray]]


def coast_groups(K_dt_M: np.ndarray, D_dt_M: np.ndarray, cycle_s: float) -> CoastGroups:
    """The recurrences of the six axes, axes with identical gains sharing one filter."""
    groups: dict[tuple[float, float], list[int]] = {}
    for axis, (a, b) in enumerate(zip(K_dt_M.tolist(), D_dt_M.tolist(), strict=True)):
        groups.setdefault((a, b), []).append(axis)
    result: CoastGroups = []
    for (a, b), axes in groups.items():
        c = a * cycle_s
        result.append((np.asarray(axes), np.array([c]), np.array([1.0, -(2.0 - b - c), 1.0 - b])))
    return result


def coast(
    x: np.ndarray, v: np.ndarray, setpoints: np.ndarray, groups: CoastGroups, cycle_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """States after each of ``len(setpoints)`` free-space cycles.

    Parameters
    ----------
    x, v : (6,)
        Pose (m, rad: position and orientation error) and velocity now.
    setpoints : (k, 6)
        The setpoint of each coming cycle (m, rad).
    groups
        From :func:`coast_groups`.
    cycle_s
        The integration step (s).

    Returns
    -------
    positions, velocities : (k, 6)
        The state at the end of each cycle.
    """
    # Relative to the start: the rounding of the recurrence then scales with the motion, not the distance to the base.
    relative = setpoints - x
    positions = np.empty_like(relative)
    for axes, numerator, denominator in groups:
        previous = -cycle_s * v[axes]  # x[-1] - x[0]
        if not relative[:, axes].any() and not previous.any():
            positions[:, axes] = 0.0  # at rest on its setpoint (orientation, mostly): stays there exactly
            continue
        # Direct form II transposed state of the filter for outputs y[-1] = 0, y[-2] = previous.
        state = np.stack([-denominator[2] * previous, np.zeros(len(axes))])
        positions[:, axes] = lfilter(numerator, denominator, relative[:, axes], axis=0, zi=state)[0]
    velocities = np.diff(positions, axis=0, prepend=np.zeros((1, 6)))
    velocities /= cycle_s
    positions += x
    return positions, velocities


def accumulate_time(t0: float, cycle_s: float, n: int) -> np.ndarray:
    """``t0`` advanced by ``cycle_s`` ``n`` times, every intermediate value (bit-identical to ``t += cycle_s`` in a loop)."""
    steps = np.full(n + 1, cycle_s)
    steps[0] = t0
    return np.add.accumulate(steps)[1:]
