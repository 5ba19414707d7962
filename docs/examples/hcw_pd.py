"""A user's control law in one file: feedback linearisation of the Hill-Clohessy-Wiltshire model,
PD on the error, and a consensus term over the neighbours' sliding variables.

    u_i = m_i [ q_id'' - f_HCW(q_i, q_i') - k_p e_i1 - k_d e_i2 - k_c sum_j a_ij (s_i - s_j) ]

with f_HCW the linearised (1) in sff's frame (y radial, z normal, x = y x z against the motion):
x'' = 2n y',  y'' = -2n x' + 3n^2 y,  z'' = -n^2 z. The sliding variable it sends is the run's
surface (13), so that neighbours flying the paper's law see it as they would any follower.

Run it (the module must be importable by the agents, e.g. from this directory):

    PYTHONPATH=docs/examples sff run paper --set 'controller.law="hcw_pd:HcwPdLaw"' \\
        --set 'controller.options={kp_per_s2 = 0.3, kd_per_s = 0.8, kc = 0.5}'

sff calls configure once, then sliding, finish and advance every control step (agents/law.py).
"""

from __future__ import annotations

from sff.agents.law import Law, LawContext
from sff.agents.surface import sig


class HcwPdLaw(Law):
    def __init__(self, context: LawContext) -> None:
        self.context = context
        options = context.options
        self.kp = float(options.get("kp_per_s2", 0.3))
        self.kd = float(options.get("kd_per_s", 0.8))
        self.kc = float(options.get("kc", 0.5))
        self.s = (0.0, 0.0, 0.0)
        self._local = (0.0, 0.0, 0.0)

    @classmethod
    def configure(cls, context: LawContext) -> HcwPdLaw:
        return cls(context)

    def sliding(self, time_s: float, state) -> tuple[float, float, float]:
        c = self.context
        g, n = c.gains, c.n_rad_s
        ref = c.desired.motion(time_s, n)  # q_d, q_d', q_d''
        e1 = [state[k] - ref[k] for k in range(3)]
        e2 = [state[3 + k] - ref[3 + k] for k in range(3)]
        self.s = tuple(e1[k] + g.a * sig(e1[k], g.g_over_h) + g.b * sig(e2[k], g.p_over_q) for k in range(3))  # (13)
        x, y, z, vx, vy, vz = state
        model = (2.0 * n * vy, -2.0 * n * vx + 3.0 * n * n * y, -n * n * z)  # linearised (1)
        self._local = tuple(c.mass_kg * (ref[6 + k] - model[k] - self.kp * e1[k] - self.kd * e2[k]) for k in range(3))
        return self.s

    def finish(self, neighbour_sliding, neighbour_weights) -> tuple[float, float, float]:
        u = list(self._local)
        for a_ij, s_j in zip(neighbour_weights, neighbour_sliding):
            for k in range(3):
                u[k] -= self.context.mass_kg * self.kc * a_ij * (self.s[k] - s_j[k])
        return (u[0], u[1], u[2])
