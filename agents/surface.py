"""The nonsingular fast terminal sliding surface (13) and its helpers. Plain numpy."""

from __future__ import annotations

import numpy as np


def sig(x: np.ndarray, exponent: float) -> np.ndarray:
    """sig^k(x) = |x|^k sign(x), elementwise."""
    return np.sign(x) * np.abs(x) ** exponent


def sliding_variable(
    position_error_m: np.ndarray, velocity_error_m_s: np.ndarray, a: float, b: float, g_over_h: float, p_over_q: float
) -> np.ndarray:
    """s_i = e_i1 + a sig^{g/h}(e_i1) + b sig^{p/q}(e_i2)   (13)"""
    return position_error_m + a * sig(position_error_m, g_over_h) + b * sig(velocity_error_m_s, p_over_q)


def sliding_variable_rate(
    position_error_m: np.ndarray,
    velocity_error_m_s: np.ndarray,
    acceleration_error_m_s2: np.ndarray,
    a: float,
    b: float,
    g_over_h: float,
    p_over_q: float,
) -> np.ndarray:
    """ds_i/dt along a motion with e_i2' = acceleration_error, the time derivative of (13)."""
    e1 = position_error_m
    e2 = velocity_error_m_s
    return (
        e2
        + a * g_over_h * np.abs(e1) ** (g_over_h - 1.0) * e2
        + b * p_over_q * np.abs(e2) ** (p_over_q - 1.0) * acceleration_error_m_s2
    )
