"""A follower's control law: the interface every law implements, the shipped laws, their registry.

The interface (``Law``): the agent builds a law once with ``configure(context)`` (a ``LawContext``:
the follower, its nominal mass, its desired motion, its neighbours and their a_ij, the control
period, the run's surface and gains (13)-(18), the Chebyshev basis and the law's own ``options``
table), then calls, every step k:

* ``sliding(t_k, x)`` -> s_i, the sliding variable (13) it sends to its neighbours (every law sends
  one: the neighbours' consensus terms use it);
* ``finish(s_nb, a_nb)`` -> u_i (N, before the plant's limit), from the neighbours' s_j as their
  links delivered them and their weights a_ij (0 for a neighbour out of the step);
* ``advance(dt, t_k+1, adapt)`` after the step (a learning law updates itself there);
* ``checkpoint()`` -> the floats to send the plant (``degraded.checkpoint_every_s``), and
  ``restore(values)`` -> bool, what a restarted follower gets back.

It reports ``network_output_m_s2``, ``weights_norm`` and ``nn_active`` each step (zero for a law
without a network). ``controller.law`` (or ``[[follower]] law``) names a shipped law of ``LAWS``
or a user's class, "package.module:Class", imported in the agent's process (``law_class``); a
user's class needs no base class, only these methods (docs/examples/lqr_law.py is one in a file).

The shipped laws: ``nftsm-cnn`` (14) and ``nftsm-cnn-delay`` (43) with the weight law (16), ``nftsm``
(14) without the network (mu_i = 0 throughout: the robust term psibar_i (18) alone covers F_i),
``pd``, and ``none`` (the nftsm-cnn sliding variable, zero thrust). One step of the NFTSM-CNN laws,
in the order the agent runs it:

1. ``prepare(t_k)``       - the desired motion at t_k, the basis zeta (9)-(11), the network
   output W_i zeta and the switch mu_i (15); none of them depends on the measured state, so
   the agent computes them before the state of step k arrives;
2. ``sliding(t_k, x)``    - errors (2), the sliding variable (13) and every term of (14)/(43)
   but the consensus sum, from the measured state x = [q_i, q_i'];
3. ``finish(s_nb)``       - adds the consensus term over the neighbours' sliding variables: u_i;
4. ``advance(dt, t_k+1)`` - integrates the weight law (16) over the step (explicit Euler) and
   prepares the next step.

Only phases 2 and 3 lie on the path between messages; each is a few dozen float operations.
The law is plain Python on floats (no numpy, no compiled code), so an agent process needs
nothing but the standard library to run it, and a process of many small agents stays small.
"""

from __future__ import annotations

import importlib
import math
import re
from dataclasses import dataclass, field
from itertools import chain
from operator import mul

from sff.agents.chebyshev import ChebyshevBasis
from sff.agents.surface import sat, sig
from sff.plant.desired import DesiredMotion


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
    # phi, the boundary layer's width in the units of s_i (m); None: the paper's law. With phi, the
    # switching functions of the reaching law become sat(s_ik / phi): tanh(3 k_u kappa s_ik / iota) of
    # (17)-(18) and the sign inside K_i2 sig^nu(s_i) = K_i2 |s_i|^nu sign(s_i).
    boundary_layer: float | None = None

    @property
    def g_over_h(self) -> float:
        return self.g / self.h

    @property
    def p_over_q(self) -> float:
        return self.p / self.q


@dataclass(frozen=True)
class LawContext:
    """What a law is configured from (``Law.configure``)."""

    follower_id: int
    mass_kg: float  # the nominal mass m_f (the plant's true mass may differ, and fall)
    desired: DesiredMotion
    n_rad_s: float  # the leader's mean motion
    dt_s: float  # the control period
    neighbour_ids: tuple[int, ...]
    neighbour_weights: tuple[float, ...]  # a_ij, in the order of neighbour_ids
    gains: LawGains  # the run's surface (13) and the paper's gains (controller.*)
    basis: ChebyshevBasis
    options: dict = field(default_factory=dict)  # [controller.options], then the follower's own options


class Law:
    """The interface of a follower's law (see the module's docstring). A base class for convenience:
    a user's law may implement the same methods without it."""

    network_output_m_s2 = (0.0, 0.0, 0.0)
    weights_norm = 0.0
    nn_active = False

    @classmethod
    def configure(cls, context: LawContext) -> Law:
        raise NotImplementedError

    def sliding(self, time_s: float, state) -> tuple[float, float, float]:
        raise NotImplementedError

    def finish(self, neighbour_sliding, neighbour_weights) -> tuple[float, float, float]:
        raise NotImplementedError

    def advance(self, dt_s: float, next_time_s: float, adapt: bool = True) -> None:
        pass

    def checkpoint(self) -> tuple[float, ...]:
        return ()

    def restore(self, values) -> bool:
        return not len(values)


class NftsmCnnController(Law):
    """Law (14) (``delay_aware=False``) or (43) (``delay_aware=True``) with adaptive law (16)."""

    DELAY_AWARE = False

    @classmethod
    def configure(cls, context: LawContext) -> NftsmCnnController:
        return cls(context.gains, context.mass_kg, context.basis, context.desired, context.n_rad_s,
                   context.neighbour_weights, delay_aware=cls.DELAY_AWARE)

    def __init__(
        self,
        gains: LawGains,
        mass_kg: float,
        basis: ChebyshevBasis,
        desired: DesiredMotion,
        n_rad_s: float,
        neighbour_weights,
        delay_aware: bool = False,
    ) -> None:
        self.gains = gains
        self.mass_kg = float(mass_kg)
        self.basis = basis
        self.desired = desired
        self.n_rad_s = float(n_rad_s)
        self.neighbour_weights = tuple(float(w) for w in neighbour_weights)  # a_ij, j in neighbours
        self.delay_aware = delay_aware
        self.weights = [[0.0] * basis.size for _ in range(3)]  # W_i (3 x m), starts at zero
        self.zeta = [0.0] * basis.size
        g = gains
        self._q_over_bp = g.q / (g.b * g.p)
        self._rho = g.rho if delay_aware else 0.0
        self.reference = (0.0,) * 9  # q_d, q_d', q_d'' at the prepared step
        self.network_output_m_s2 = (0.0, 0.0, 0.0)  # W_i zeta
        self.nn_active = True  # mu_i (15)
        self.weights_norm = 0.0  # |W_i|_F at the prepared step, before (16) acts on it
        self.sliding_m = (0.0, 0.0, 0.0)
        self._local = (0.0, 0.0, 0.0)
        self._prepared_for: float | None = None
        self._weights_changed = True

    def prepare(self, time_s: float) -> None:
        """Phase 1 for step t_k: everything that does not depend on the measured state."""
        self.reference = self.desired.motion(time_s, self.n_rad_s)
        zeta = self.zeta = self.basis(self.reference)  # (9)-(10)
        net = self.network_output_m_s2 = tuple(sum(map(mul, row, zeta)) for row in self.weights)  # (11)
        self.nn_active = math.sqrt(net[0] ** 2 + net[1] ** 2 + net[2] ** 2) <= self.gains.switch_threshold  # (15)
        if self._weights_changed:  # |W_i|_F; W_i changes only while mu_i = 1
            flat = list(chain.from_iterable(self.weights))
            self.weights_norm = math.sqrt(sum(map(mul, flat, flat)))
            self._weights_changed = False
        self._prepared_for = time_s

    def sliding(self, time_s: float, state) -> tuple[float, float, float]:
        """Phase 2: s_i (13) from the measured state [q_i, q_i'] (6 floats) at t_k, and the terms
        of (14)/(43) but the consensus sum:

        u = -m_f (q/(b p)) (I + a (g/h) diag|e_i1|^{g/h-1}) sig^{2-p/q}(e_i2)
            -m_f [K_i1 s_i + K_i2 sig^nu(s_i) + mu_i (W_i zeta + psi_i) + (1 - mu_i) psibar_i] - m_f rho_i s_i

        With a boundary layer phi (``gains.boundary_layer``) the reaching law's switching functions
        are sat(s_ik / phi): psi_ik = kappa1 sat(s_ik / phi), psibar_ik = kappa2 sat(s_ik / phi) and
        K_i2 |s_ik|^nu sat(s_ik / phi) - only the sign is smoothed, the power |s|^nu stays. The
        equivalent term's sig^{2-p/q}(e_i2) is of the velocity error, not of s, and stays.
        """
        if self._prepared_for != time_s:
            self.prepare(time_s)
        g = self.gains
        a, b, g_over_h, p_over_q, nu = g.a, g.b, g.g_over_h, g.p_over_q, g.nu
        ref, net, mass = self.reference, self.network_output_m_s2, self.mass_kg
        nn_active, kappa = self.nn_active, (g.kappa1 if self.nn_active else g.kappa2)
        gain = 3.0 * g.k_u * kappa / g.iota
        phi = g.boundary_layer
        s, local = [], []
        for k in range(3):
            e1 = state[k] - ref[k]  # (2)
            e2 = state[3 + k] - ref[3 + k]
            s_k = e1 + a * sig(e1, g_over_h) + b * sig(e2, p_over_q)  # (13)
            equivalent = self._q_over_bp * (1.0 + a * g_over_h * abs(e1) ** (g_over_h - 1.0)) * sig(e2, 2.0 - p_over_q)
            if phi is None:
                robust = kappa * math.tanh(gain * s_k)  # psi_i (17) or psibar_i (18)
                power = sig(s_k, nu)
            else:  # the boundary layer: sign(s_ik) -> sat(s_ik / phi) in (17)-(18) and in sig^nu
                switch = sat(s_k / phi)
                robust = kappa * switch
                power = abs(s_k) ** nu * switch
            compensation = net[k] + robust if nn_active else robust
            reaching = g.k1[k] * s_k + g.k2[k] * power + compensation + self._rho * s_k
            s.append(s_k)
            local.append(-mass * (equivalent + reaching))
        self.sliding_m = s = (s[0], s[1], s[2])
        self._local = local
        return s

    def finish(self, neighbour_sliding, neighbour_weights=None) -> tuple[float, float, float]:
        """Phase 3: u_i of (14)/(43) in N, before the plant's thrust limit: the local terms plus
        -m_f sum_j a_ij (s_i - s_j), the s_j in the order of ``neighbour_weights`` (a neighbour
        that is gone gets a_ij = 0)."""
        weights = self.neighbour_weights if neighbour_weights is None else neighbour_weights
        s, mass = self.sliding_m, self.mass_kg
        u = list(self._local)
        for a_ij, s_j in zip(weights, neighbour_sliding):
            for k in range(3):
                u[k] -= mass * a_ij * (s[k] - s_j[k])
        return (u[0], u[1], u[2])

    def advance(self, dt_s: float, next_time_s: float, adapt: bool = True) -> None:
        """Phase 4: W_i += dt (sigma_i1 s_i zeta^T - sigma_i1 sigma_i2 W_i) while mu_i = 1 (16),
        W_i frozen while mu_i = 0; then phase 1 of the next step."""
        if adapt and self.nn_active:
            g = self.gains
            rate, decay = dt_s * g.sigma1, g.sigma2
            zeta = self.zeta
            for row, s_k in zip(self.weights, self.sliding_m):
                row[:] = [w + rate * (s_k * z - decay * w) for w, z in zip(row, zeta)]
            self._weights_changed = True
        self.prepare(next_time_s)

    def set_weights(self, flat) -> None:
        """W_i from a row-major sequence of 3 m floats (a checkpoint)."""
        m = self.basis.size
        self.weights = [list(map(float, flat[k * m : (k + 1) * m])) for k in range(3)]
        self._weights_changed = True
        if self._prepared_for is not None:
            self.prepare(self._prepared_for)

    def flat_weights(self) -> tuple[float, ...]:
        return tuple(w for row in self.weights for w in row)

    def checkpoint(self) -> tuple[float, ...]:
        return self.flat_weights()

    def restore(self, values) -> bool:
        if len(values) != 3 * self.basis.size:
            return False
        self.set_weights(values)
        return True


class NftsmCnnDelayController(NftsmCnnController):
    """Law (43): (14) with the extra damping rho_i s_i, for delayed links."""

    DELAY_AWARE = True


class NftsmController(NftsmCnnController):
    """Law "nftsm": (14) without the Chebyshev network - W_i stays zero and mu_i = 0 throughout, so the
    robust term psibar_i (18), with kappa2, covers the lumped F_i alone. The ablation of the paper's
    contribution (``sff sweep cnn-ablation``)."""

    def prepare(self, time_s: float) -> None:
        super().prepare(time_s)
        self.nn_active = False

    def advance(self, dt_s: float, next_time_s: float, adapt: bool = True) -> None:
        self.prepare(next_time_s)


class PdController(NftsmCnnController):
    """A follower's law "pd": u_i = m_i (q_id'' - k_p e_i1 - k_d e_i2), no consensus term, no
    network (W_i stays zero, mu_i = 0). It still computes and sends s_i (13) with the run's
    surface, so that its neighbours' laws see it as they would any follower. The law a foreign
    agent of docs/PROTOCOL.md may implement in a few lines. Its gains: the follower's [pd] table
    (in ``options`` as kp_per_s2, kd_per_s)."""

    @classmethod
    def configure(cls, context: LawContext) -> PdController:
        return cls(context.gains, context.mass_kg, context.basis, context.desired, context.n_rad_s,
                   context.neighbour_weights, kp_per_s2=float(context.options.get("kp_per_s2", 0.25)),
                   kd_per_s=float(context.options.get("kd_per_s", 0.7)))

    def __init__(self, *args, kp_per_s2: float, kd_per_s: float, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kp_per_s2, self.kd_per_s = float(kp_per_s2), float(kd_per_s)
        self.nn_active = False

    def prepare(self, time_s: float) -> None:
        self.reference = self.desired.motion(time_s, self.n_rad_s)
        self._prepared_for = time_s

    def sliding(self, time_s: float, state) -> tuple[float, float, float]:
        if self._prepared_for != time_s:
            self.prepare(time_s)
        g, ref, mass = self.gains, self.reference, self.mass_kg
        s, local = [], []
        for k in range(3):
            e1 = state[k] - ref[k]  # (2)
            e2 = state[3 + k] - ref[3 + k]
            s.append(e1 + g.a * sig(e1, g.g_over_h) + g.b * sig(e2, g.p_over_q))  # (13)
            local.append(mass * (ref[6 + k] - self.kp_per_s2 * e1 - self.kd_per_s * e2))
        self.sliding_m = s = (s[0], s[1], s[2])
        self._local = local
        return s

    def finish(self, neighbour_sliding, neighbour_weights=None) -> tuple[float, float, float]:
        u = self._local
        return (u[0], u[1], u[2])

    def advance(self, dt_s: float, next_time_s: float, adapt: bool = True) -> None:
        self.prepare(next_time_s)


# The shipped laws, by the name a scenario gives (controller.law, [[follower]] law). "none" flies
# no thrust (the agent's core zeroes u_i) but sends the nftsm-cnn sliding variable.
LAWS: dict[str, type] = {
    "nftsm-cnn": NftsmCnnController,
    "nftsm-cnn-delay": NftsmCnnDelayController,
    "nftsm": NftsmController,
    "pd": PdController,
    "none": NftsmCnnController,
}
USER_LAW = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")  # package.module:Class
REQUIRED_METHODS = ("configure", "sliding", "finish", "advance", "checkpoint", "restore")


class LawFailed(Exception):
    """A follower's law raised while the run flew it: the run is not that law's result."""

    def __init__(self, follower_id: int, step: int, law: str, where: str, error: BaseException) -> None:
        import traceback

        self.traceback = "".join(traceback.format_exception(error)).rstrip()
        super().__init__(f"follower {follower_id}: its law ({law}) raised in {where} at step {step}: "
                         f"{type(error).__name__}: {error}")


class LawError(Exception):
    """A law name that names no shipped law and no importable class with the law's methods."""


def law_class(name: str) -> type:
    """The class of a shipped law, or of a user's "package.module:Class" (imported here)."""
    if name in LAWS:
        return LAWS[name]
    if not USER_LAW.match(name):
        raise LawError(f"law {name!r} is neither a shipped law ({', '.join(LAWS)}) nor \"package.module:Class\"")
    module_name, class_name = name.split(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # the user's module: any error in it is theirs to see
        raise LawError(f"law {name!r}: cannot import {module_name} ({type(error).__name__}: {error}); is it on "
                       f"the agent's PYTHONPATH?") from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise LawError(f"law {name!r}: {module_name} has no class {class_name}")
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise LawError(f"law {name!r}: {class_name} lacks {', '.join(missing)} (agents/law.py: the law interface)")
    return cls
