"""Thruster allocation: a desired body-frame force to twelve unidirectional thrusters.

Each body axis has a pair of thrusters pushing along +axis and a pair along -axis.  A
desired force component is given to the pair pushing its way, half to each thruster, so
that a pure translation command gives no net torque; each thruster is then saturated at
``max_thrust`` (N).
"""

from __future__ import annotations

import numpy as np

__all__ = ["allocate", "wrench"]


def allocate(f_body: np.ndarray, thruster_axis: np.ndarray, max_thrust: float) -> np.ndarray:
    """Thruster magnitudes (k, 12) in N for desired body-frame forces ``f_body`` (k, 3).

    ``thruster_axis`` (12, 3) are the unit thrust directions; each must be +-e_x, e_y or e_z.
    """
    # projection of each desired force on each thruster's axis; only the pair facing it fires
    proj = f_body @ thruster_axis.T                        # (k, 12)
    mag = 0.5 * np.maximum(proj, 0.0)                      # half of the component to each of the pair
    return np.minimum(mag, max_thrust)


def wrench(mag: np.ndarray, thruster_pos: np.ndarray, thruster_axis: np.ndarray):
    """Body-frame force (k, 3) and torque about the centre of mass (k, 3) of thrusts ``mag`` (k, 12)."""
    f = mag @ thruster_axis                                                  # sum_j mag_j a_j
    tau = mag @ np.cross(thruster_pos, thruster_axis)                        # sum_j mag_j (r_j x a_j)
    return f, tau
