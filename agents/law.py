"""The distributed NFTSM-CNN control laws (14) and (43) for one follower. Plain numpy.

A follower's step is split in two so that the agent process can publish its sliding variable
before it has heard from its neighbours:

1. ``begin_step`` - errors, the sliding variable (13), the basis (9)-(11), the switch (15),
   the robust terms (17)-(18) and every term of (14)/(43) except the consensus sum;
2. ``finish_step`` - adds the consensus term over the neighbours' sliding variables;
3. ``adapt`` - integrates the weight law (16) over the step (explicit Euler, dt of the plant).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.chebyshev import ChebyshevBasis
from agents.surface import sig, sliding_variable

LAWS = ("nftsm-cnn", "nftsm-cnn-delay", "none")


@dataclass(frozen=True)
class LawGains:
    """Every constant of (13)-(18) and (43), named as in the paper."""

    a: float
    b: float
    g: float
    h: float
    p: float
    q: float
    nu: float  # exponent of K_i2 sig^nu(s_i); the paper prints nu = p/q
    k1: tuple[float, float, float]  # diag of K_i1
    k2: tuple[float, float, float]  # diag of K_i2
    kappa1: float  # robust gain of psi_i (17), >= eps_iM
    kappa2: float  # robust gain of psibar_i (18), >= F_iM
    iota: float  # iota_i of (17)-(18)
    k_u: float  # 0.2785 in (17)-(18)
    sigma1: float  # sigma_i1 of (16)
    sigma2: float  # sigma_i2 of (16)
    switch_threshold: float  # F_iM of (15)
    rho: float = 0.0  # extra damping rho_i of (43); 0 for (14)

    @property
    def g_over_h(self) -> float:
        return self.g / self.h

    @property
    def p_over_q(self) -> float:
        return self.p / self.q


@dataclass
class StepTerms:
    """What one follower computed at one step, kept for recording and for the second half."""

    position_error_m: np.ndarray
    velocity_error_m_s: np.ndarray
    sliding: np.ndarray
    zeta: np.ndarray
    network_output_m_s2: np.ndarray  # W_i zeta
    nn_active: bool  # mu_i(t) of (15)
    local_thrust_n: np.ndarray  # (14) or (43) without the consensus term


class NftsmCnnController:
    """Law (14) (``delay_aware=False``) or (43) (``delay_aware=True``) with adaptive law (16)."""

    def __init__(
        self,
        gains: LawGains,
        mass_kg: float,
        basis: ChebyshevBasis,
        neighbour_weights: np.ndarray,
        delay_aware: bool = False,
    ) -> None:
        self.gains = gains
        self.mass_kg = float(mass_kg)
        self.basis = basis
        self.neighbour_weights = np.asarray(neighbour_weights, dtype=float)  # a_ij, j in neighbours
        self.degree = float(self.neighbour_weights.sum())
        self.delay_aware = delay_aware
        self.weights = np.zeros((3, basis.size))  # W_i, starts at zero
        self.k1 = np.asarray(gains.k1, dtype=float)
        self.k2 = np.asarray(gains.k2, dtype=float)
        self._terms: StepTerms | None = None

    def begin_step(
        self, q: np.ndarray, v: np.ndarray, q_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray
    ) -> StepTerms:
        g = self.gains
        e1 = q - q_d  # (2)
        e2 = v - v_d
        s = sliding_variable(e1, e2, g.a, g.b, g.g_over_h, g.p_over_q)  # (13)
        zeta = self.basis(q_d, v_d, a_d)  # (9)-(11)
        w_zeta = self.weights @ zeta
        nn_active = bool(np.sqrt(w_zeta @ w_zeta) <= g.switch_threshold)  # (15)
        if nn_active:
            psi = g.kappa1 * np.tanh(3.0 * g.k_u * g.kappa1 * s / g.iota)  # (17)
            compensation = w_zeta + psi
        else:
            compensation = g.kappa2 * np.tanh(3.0 * g.k_u * g.kappa2 * s / g.iota)  # (18)
        equivalent = (g.q / (g.b * g.p)) * (1.0 + g.a * g.g_over_h * np.abs(e1) ** (g.g_over_h - 1.0)) * sig(
            e2, 2.0 - g.p_over_q
        )
        reaching = self.k1 * s + self.k2 * sig(s, g.nu) + compensation
        if self.delay_aware:
            reaching = reaching + g.rho * s  # (43): extra damping rho_i s_i
        local = -self.mass_kg * (equivalent + reaching)  # (14)/(43) without the consensus sum
        self._terms = StepTerms(e1, e2, s, zeta, w_zeta, nn_active, local)
        return self._terms

    def consensus_thrust(self, sliding: np.ndarray, neighbour_sliding: np.ndarray) -> np.ndarray:
        """-m_f sum_j a_ij (s_i - s_j)   (14); with delayed s_j it is the last term of (43).

        neighbour_sliding: (degree, 3), rows in the order of ``neighbour_weights``.
        """
        if neighbour_sliding.shape[0] == 0:
            return np.zeros(3)
        return -self.mass_kg * (self.degree * sliding - self.neighbour_weights @ neighbour_sliding)

    def finish_step(self, neighbour_sliding: np.ndarray) -> np.ndarray:
        """The commanded thrust u_i of (14)/(43), in N (before the plant's thrust limit)."""
        terms = self._terms
        if terms is None:
            raise RuntimeError("finish_step called before begin_step")
        return terms.local_thrust_n + self.consensus_thrust(terms.sliding, neighbour_sliding)

    def adapt(self, dt_s: float) -> None:
        """W_i' = mu_i (sigma_i1 s_i zeta^T - sigma_i1 sigma_i2 W_i)   (16), one Euler step."""
        terms = self._terms
        if terms is None or not terms.nn_active:
            return
        g = self.gains
        self.weights += (dt_s * g.sigma1) * (np.outer(terms.sliding, terms.zeta) - g.sigma2 * self.weights)

    @property
    def weights_norm(self) -> float:
        """Frobenius norm of W_i."""
        return float(np.sqrt(np.sum(self.weights * self.weights)))
