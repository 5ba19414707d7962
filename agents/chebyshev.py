"""The Chebyshev neural network's basis zeta(q_d, q_d', q_d'') of (9)-(11).

The paper builds the basis from the desired signals only (9 inputs) but gives neither the
polynomial order nor any input scaling. This module uses the functional-link "enhanced
pattern" of Patra and Kot and of Zou and Kumar (the paper's refs [9], [12]):

    zeta = [1, T_1(x_1..x_9), T_2(x_1..x_9), ..., T_order(x_1..x_9)],   m = 1 + 9 * order

with x = clip(input / scale, -1, 1), the scales being the follower's position, velocity and
acceleration scales (by default the amplitudes of its desired trajectory), so that every
input uses the interval [-1, 1] on which the polynomials are bounded by 1.
"""

from __future__ import annotations

import numpy as np
from numba import njit

N_INPUTS = 9


def basis_size(order: int) -> int:
    """m, the number of basis functions for a given polynomial order."""
    return 1 + N_INPUTS * order


@njit(cache=True)
def chebyshev_basis(q_d, v_d, a_d, inverse_scale, order):
    """zeta of (10)-(11): T_0 = 1, T_1 = x, T_{k+1} = 2 x T_k - T_{k-1} on the scaled inputs."""
    x = np.empty(N_INPUTS)
    for k in range(3):
        x[k] = q_d[k]
        x[3 + k] = v_d[k]
        x[6 + k] = a_d[k]
    zeta = np.empty(1 + N_INPUTS * order)
    zeta[0] = 1.0
    for j in range(N_INPUTS):
        xj = min(1.0, max(-1.0, x[j] * inverse_scale[j]))
        t_prev = 1.0
        t_curr = xj
        zeta[1 + j] = t_curr
        for k in range(2, order + 1):
            t_prev, t_curr = t_curr, 2.0 * xj * t_curr - t_prev
            zeta[1 + (k - 1) * N_INPUTS + j] = t_curr
    return zeta


class ChebyshevBasis:
    """zeta for one follower, with its input scales."""

    def __init__(self, order: int, position_scale_m: float, velocity_scale_m_s: float, acceleration_scale_m_s2: float):
        if order < 1:
            raise ValueError(f"Chebyshev order must be >= 1, not {order}")
        for name, value in (
            ("position_scale_m", position_scale_m),
            ("velocity_scale_m_s", velocity_scale_m_s),
            ("acceleration_scale_m_s2", acceleration_scale_m_s2),
        ):
            if not value > 0.0:
                raise ValueError(f"Chebyshev {name} must be > 0, not {value}")
        self.order = int(order)
        self.size = basis_size(order)
        self.inverse_scale = 1.0 / np.repeat([position_scale_m, velocity_scale_m_s, acceleration_scale_m_s2], 3)

    def __call__(self, q_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray) -> np.ndarray:
        return chebyshev_basis(q_d, v_d, a_d, self.inverse_scale, self.order)
