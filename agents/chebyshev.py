"""The Chebyshev neural network's basis zeta(q_d, q_d', q_d'') of (9)-(11).

The paper builds the basis from the desired signals only (9 inputs) but gives neither the
polynomial order nor any input scaling. This module uses the functional-link "enhanced
pattern" of Patra and Kot and of Zou and Kumar (the paper's refs [9], [12]):

    zeta = [1, T_1(x_1..x_9), T_2(x_1..x_9), ..., T_order(x_1..x_9)],   m = 1 + 9 * order

with x = clip(input / scale, -1, 1), the scales being the follower's position, velocity and
acceleration scales (by default the amplitudes of its desired trajectory), so that every
input uses the interval [-1, 1] on which the polynomials are bounded by 1. Plain Python.
"""

from __future__ import annotations

N_INPUTS = 9


def basis_size(order: int) -> int:
    """m, the number of basis functions for a given polynomial order."""
    return 1 + N_INPUTS * order


def chebyshev_basis(inputs, inverse_scale, order: int) -> list[float]:
    """zeta of (10)-(11): T_0 = 1, T_1 = x, T_{k+1} = 2 x T_k - T_{k-1} on the scaled inputs
    (inputs: q_d, q_d', q_d'' as 9 floats)."""
    x = [min(1.0, max(-1.0, u * w)) for u, w in zip(inputs, inverse_scale)]
    zeta = [1.0, *x]
    previous, current = [1.0] * N_INPUTS, x
    for _ in range(2, order + 1):
        previous, current = current, [2.0 * xj * c - p for xj, c, p in zip(x, current, previous)]
        zeta.extend(current)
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
        self.inverse_scale = tuple(1.0 / s for s in (position_scale_m,) * 3 + (velocity_scale_m_s,) * 3
                                   + (acceleration_scale_m_s2,) * 3)

    def __call__(self, reference) -> list[float]:
        return chebyshev_basis(reference, self.inverse_scale, self.order)
