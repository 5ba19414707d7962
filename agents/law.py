"""The distributed NFTSM-CNN control laws (14) and (43) for one follower.

One step of a follower, in the order the agent process runs it:

1. ``prepare(t_k)``       - the desired motion at t_k, the basis zeta (9)-(11), the network
   output W_i zeta and the switch mu_i (15); none of them depends on the measured state, so
   the agent computes them before the state of step k arrives;
2. ``sliding(t_k, x)``    - errors (2), the sliding variable (13) and every term of (14)/(43)
   but the consensus sum, from the measured state x = [q_i, q_i'];
3. ``finish(s_nb)``       - adds the consensus term over the neighbours' sliding variables: u_i;
4. ``advance(dt, t_k+1)`` - integrates the weight law (16) over the step (explicit Euler) and
   prepares the next step.

The arithmetic lives in numba kernels, one small function per equation, composed into one
compiled call per phase; only phases 2 and 3 lie on the path between messages. The kernels
take two vectors, the follower's constants ``p`` and its working values ``w``, laid out by the
offsets below (a call into compiled code costs per argument on this kind of machine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.chebyshev import ChebyshevBasis, chebyshev_basis
from agents.surface import sig, sliding_variable
from plant.desired import DesiredTrajectory, evaluate_desired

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
    rho: float = 0.0  # extra damping rho_i of (43)

    @property
    def g_over_h(self) -> float:
        return self.g / self.h

    @property
    def p_over_q(self) -> float:
        return self.p / self.q


def _layout(*fields: tuple[str, int]) -> tuple[dict[str, int], int]:
    offsets, at = {}, 0
    for name, size in fields:
        offsets[name] = at
        at += size
    return offsets, at


# p: the follower's constants.
_P, P_SIZE = _layout(
    ("a", 1), ("b", 1), ("g_over_h", 1), ("p_over_q", 1), ("q_over_bp", 1), ("nu", 1), ("k1", 3), ("k2", 3),
    ("kappa1", 1), ("kappa2", 1), ("iota", 1), ("k_u", 1), ("rho", 1), ("mass", 1), ("sigma1", 1), ("sigma2", 1),
    ("switch", 1), ("order", 1), ("inverse_scale", 9),
    ("n", 1), ("pco", 1), ("rho_m", 1), ("phase_rad", 1), ("offset_m", 1),  # desired motion
)
P_A, P_B, P_GH, P_PQ, P_QBP, P_NU, P_K1, P_K2 = (_P[k] for k in ("a", "b", "g_over_h", "p_over_q", "q_over_bp", "nu", "k1", "k2"))
P_KAPPA1, P_KAPPA2, P_IOTA, P_KU, P_RHO, P_MASS = (_P[k] for k in ("kappa1", "kappa2", "iota", "k_u", "rho", "mass"))
P_SIGMA1, P_SIGMA2, P_SWITCH, P_ORDER, P_SCALE = (_P[k] for k in ("sigma1", "sigma2", "switch", "order", "inverse_scale"))
P_DESIRED = _P["n"]  # n, pco, rho_m, phase_rad, offset_m

# w: the working values of a step.
_W, W_SIZE = _layout(
    ("reference", 9),  # q_d, q_d', q_d''
    ("network", 3),  # W_i zeta
    ("e1", 3), ("e2", 3), ("s", 3), ("local", 3), ("thrust", 3),
    ("nn_active", 1), ("weights_norm", 1),
)
W_REF, W_NET, W_E1, W_E2, W_S, W_LOCAL, W_THRUST, W_NN, W_WNORM = (
    _W[k] for k in ("reference", "network", "e1", "e2", "s", "local", "thrust", "nn_active", "weights_norm"))


@njit(cache=True)
def network_output(weights, zeta, out):
    """W_i zeta, the network's estimate of F_i   (11)"""
    for k in range(3):
        acc = 0.0
        for j in range(zeta.shape[0]):
            acc += weights[k, j] * zeta[j]
        out[k] = acc


@njit(cache=True)
def local_thrust(e1, e2, s, w_zeta, nn_active, p, out):
    """(14) without its consensus sum; with rho_i > 0 also (43)'s extra damping -m_f rho_i s_i:

    u = -m_f (q/(b p)) (I + a (g/h) diag|e_i1|^{g/h-1}) sig^{2-p/q}(e_i2)
        -m_f [K_i1 s_i + K_i2 sig^nu(s_i) + mu_i (W_i zeta + psi_i) + (1 - mu_i) psibar_i] - m_f rho_i s_i
    """
    a, g_over_h, p_over_q, q_over_bp, nu = p[P_A], p[P_GH], p[P_PQ], p[P_QBP], p[P_NU]
    kappa1, kappa2, iota, k_u, rho, mass = p[P_KAPPA1], p[P_KAPPA2], p[P_IOTA], p[P_KU], p[P_RHO], p[P_MASS]
    for k in range(3):
        equivalent = q_over_bp * (1.0 + a * g_over_h * abs(e1[k]) ** (g_over_h - 1.0)) * sig(e2[k], 2.0 - p_over_q)
        if nn_active:
            compensation = w_zeta[k] + kappa1 * math.tanh(3.0 * k_u * kappa1 * s[k] / iota)  # (17)
        else:
            compensation = kappa2 * math.tanh(3.0 * k_u * kappa2 * s[k] / iota)  # (18)
        reaching = p[P_K1 + k] * s[k] + p[P_K2 + k] * sig(s[k], nu) + compensation + rho * s[k]
        out[k] = -mass * (equivalent + reaching)


@njit(cache=True)
def consensus_thrust(s, neighbour_sliding, neighbour_weights, mass_kg, out):
    """out += -m_f sum_j a_ij (s_i - s_j): the last term of (14), or of (43) with delayed s_j.

    neighbour_sliding: rows s_j in the order of neighbour_weights (an array or a tuple of 3-tuples).
    """
    for j, s_j in enumerate(neighbour_sliding):
        for k in range(3):
            out[k] -= mass_kg * neighbour_weights[j] * (s[k] - s_j[k])


@njit(cache=True)
def adapt_weights(weights, s, zeta, dt_s, sigma1, sigma2):
    """W_i += dt (sigma_i1 s_i zeta^T - sigma_i1 sigma_i2 W_i), applied while mu_i = 1   (16)"""
    for k in range(3):
        for j in range(zeta.shape[0]):
            weights[k, j] += dt_s * sigma1 * (s[k] * zeta[j] - sigma2 * weights[k, j])


@njit(cache=True)
def _prepare(time_s, p, w, weights, zeta):
    """Phase 1: desired motion, basis (9)-(10), network output (11), switch (15), |W_i|_F."""
    d = P_DESIRED
    q_d, v_d, a_d = evaluate_desired(time_s, p[d], p[d + 1 : d + 2], p[d + 2 : d + 3], p[d + 3 : d + 4], p[d + 4 : d + 5])
    w[W_REF : W_REF + 3] = q_d[0]
    w[W_REF + 3 : W_REF + 6] = v_d[0]
    w[W_REF + 6 : W_REF + 9] = a_d[0]
    zeta[:] = chebyshev_basis(q_d[0], v_d[0], a_d[0], p[P_SCALE : P_SCALE + 9], int(p[P_ORDER]))
    network = w[W_NET : W_NET + 3]
    network_output(weights, zeta, network)
    norm = math.sqrt(network[0] ** 2 + network[1] ** 2 + network[2] ** 2)
    w[W_NN] = 1.0 if norm <= p[P_SWITCH] else 0.0  # mu_i (15)
    w[W_WNORM] = math.sqrt(np.sum(weights * weights))


@njit(cache=True)
def _sliding(state, p, w):
    """Phase 2: errors (2), sliding variable (13), local terms of (14)/(43); returns s_i."""
    e1 = w[W_E1 : W_E1 + 3]
    e2 = w[W_E2 : W_E2 + 3]
    s = w[W_S : W_S + 3]
    for k in range(3):
        e1[k] = state[k] - w[W_REF + k]
        e2[k] = state[3 + k] - w[W_REF + 3 + k]
    s[:] = sliding_variable(e1, e2, p[P_A], p[P_B], p[P_GH], p[P_PQ])
    local_thrust(e1, e2, s, w[W_NET : W_NET + 3], w[W_NN] > 0.5, p, w[W_LOCAL : W_LOCAL + 3])
    return (s[0], s[1], s[2])


@njit(cache=True)
def _finish(neighbour_sliding, neighbour_weights, p, w):
    """Phase 3: u_i = local terms + consensus term; returns u_i."""
    thrust = w[W_THRUST : W_THRUST + 3]
    thrust[:] = w[W_LOCAL : W_LOCAL + 3]
    consensus_thrust(w[W_S : W_S + 3], neighbour_sliding, neighbour_weights, p[P_MASS], thrust)
    return (thrust[0], thrust[1], thrust[2])


@njit(cache=True)
def _adapt_and_prepare(adapt, dt_s, next_time_s, p, w, weights, zeta):
    """Phase 4: (16) over the step just taken (while mu_i = 1), then phase 1 of the next step."""
    if adapt and w[W_NN] > 0.5:
        adapt_weights(weights, w[W_S : W_S + 3], zeta, dt_s, p[P_SIGMA1], p[P_SIGMA2])
    _prepare(next_time_s, p, w, weights, zeta)


class NftsmCnnController:
    """Law (14) (``delay_aware=False``) or (43) (``delay_aware=True``) with adaptive law (16)."""

    def __init__(
        self,
        gains: LawGains,
        mass_kg: float,
        basis: ChebyshevBasis,
        desired: DesiredTrajectory,
        neighbour_weights: np.ndarray,
        delay_aware: bool = False,
    ) -> None:
        if len(desired.rho_m) != 1:
            raise ValueError("a controller follows the desired motion of one follower")
        self.gains = gains
        self.mass_kg = float(mass_kg)
        self.basis = basis
        self.desired = desired
        self.neighbour_weights = np.asarray(neighbour_weights, dtype=np.float64)  # a_ij, j in neighbours
        self.delay_aware = delay_aware
        self.weights = np.zeros((3, basis.size))  # W_i, starts at zero
        self.zeta = np.zeros(basis.size)
        g = gains
        p = np.zeros(P_SIZE)
        for name, value in (
            ("a", g.a), ("b", g.b), ("g_over_h", g.g_over_h), ("p_over_q", g.p_over_q),
            ("q_over_bp", g.q / (g.b * g.p)), ("nu", g.nu), ("kappa1", g.kappa1), ("kappa2", g.kappa2),
            ("iota", g.iota), ("k_u", g.k_u), ("rho", g.rho if delay_aware else 0.0), ("mass", self.mass_kg),
            ("sigma1", g.sigma1), ("sigma2", g.sigma2), ("switch", g.switch_threshold), ("order", basis.order),
            ("n", desired.n_rad_s), ("pco", float(desired.kind_is_pco[0])), ("rho_m", desired.rho_m[0]),
            ("phase_rad", desired.phase_rad[0]), ("offset_m", desired.offset_m[0]),
        ):
            p[_P[name]] = value
        p[P_K1 : P_K1 + 3] = g.k1
        p[P_K2 : P_K2 + 3] = g.k2
        p[P_SCALE : P_SCALE + 9] = basis.inverse_scale
        self.parameters = p
        self.work = np.zeros(W_SIZE)
        self._prepared_for: float | None = None

    # Views of the working values, for recording and tests.
    @property
    def nn_active(self) -> bool:
        """mu_i(t) of (15) at the prepared step."""
        return bool(self.work[W_NN] > 0.5)

    @property
    def weights_norm(self) -> float:
        """|W_i|_F at the prepared step, before (16) acts on it."""
        return float(self.work[W_WNORM])

    @property
    def sliding_m(self) -> np.ndarray:
        return self.work[W_S : W_S + 3]

    @property
    def network_output_m_s2(self) -> np.ndarray:
        return self.work[W_NET : W_NET + 3]

    @property
    def reference(self) -> np.ndarray:
        """q_d, q_d', q_d'' at the prepared step."""
        return self.work[W_REF : W_REF + 9]

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) every phase on a throwaway copy, so that the
        first real step does not pay for it."""
        twin = NftsmCnnController(self.gains, self.mass_kg, self.basis, self.desired, self.neighbour_weights,
                                  self.delay_aware)
        twin.prepare(0.0)
        twin.sliding(0.0, (0.0,) * 6)
        twin.finish(tuple((0.0, 0.0, 0.0) for _ in self.neighbour_weights))
        twin.advance(1e-3, 1e-3)

    def prepare(self, time_s: float) -> None:
        """Phase 1 for step t_k: everything that does not depend on the measured state."""
        _prepare(time_s, self.parameters, self.work, self.weights, self.zeta)
        self._prepared_for = time_s

    def sliding(self, time_s: float, state) -> tuple[float, float, float]:
        """Phase 2: s_i (13) from the measured state [q_i, q_i'] (6 floats) at t_k."""
        if self._prepared_for != time_s:
            self.prepare(time_s)
        return _sliding(state, self.parameters, self.work)

    def finish(self, neighbour_sliding, neighbour_weights: np.ndarray | None = None) -> tuple[float, float, float]:
        """Phase 3: u_i of (14)/(43) in N, before the plant's thrust limit. neighbour_sliding:
        the s_j in the order of ``neighbour_weights``, as a (degree, 3) array or a tuple of 3-tuples;
        neighbour_weights overrides the a_ij (a neighbour that is gone gets 0)."""
        if len(neighbour_sliding) == 0:
            neighbour_sliding = np.zeros((0, 3))
        weights = self.neighbour_weights if neighbour_weights is None else neighbour_weights
        return _finish(neighbour_sliding, weights, self.parameters, self.work)

    def advance(self, dt_s: float, next_time_s: float, adapt: bool = True) -> None:
        """Phase 4: integrate (16) over the step (W_i frozen while mu_i = 0), then prepare the next."""
        _adapt_and_prepare(adapt, dt_s, next_time_s, self.parameters, self.work, self.weights, self.zeta)
        self._prepared_for = next_time_s
