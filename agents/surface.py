"""The nonsingular fast terminal sliding surface (13) and its helpers (numba kernels)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def sig(x, exponent):
    """sig^k(x) = |x|^k sign(x) for a scalar."""
    if x > 0.0:
        return x**exponent
    if x < 0.0:
        return -((-x) ** exponent)
    return 0.0


@njit(cache=True)
def sliding_variable(position_error_m, velocity_error_m_s, a, b, g_over_h, p_over_q):
    """s_i = e_i1 + a sig^{g/h}(e_i1) + b sig^{p/q}(e_i2), elementwise   (13)"""
    s = np.empty(3)
    for k in range(3):
        e1 = position_error_m[k]
        s[k] = e1 + a * sig(e1, g_over_h) + b * sig(velocity_error_m_s[k], p_over_q)
    return s


def sliding_variable_rate(e1, e2, e2_dot, a: float, b: float, g_over_h: float, p_over_q: float) -> np.ndarray:
    """ds_i/dt of (13) along a motion with e_i2' = e2_dot (numpy; for tests and analysis)."""
    e1, e2, e2_dot = (np.asarray(x, dtype=float) for x in (e1, e2, e2_dot))
    return e2 + a * g_over_h * np.abs(e1) ** (g_over_h - 1.0) * e2 + b * p_over_q * np.abs(e2) ** (p_over_q - 1.0) * e2_dot

