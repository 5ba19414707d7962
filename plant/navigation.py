"""What a follower's agent receives of its own state: the truth plus a bias and seeded noise.

Per follower and axis of the leader's frame, q_nav = q + b_q + n_q and q_nav' = q' + b_v + n_v,
with the biases fixed (``[navigation] position_bias_m``, ``velocity_bias_m_s``) and the noises
Gaussian, drawn afresh every step from the follower's own stream of the run's seed. The plant
sends the measured state in its State messages and records both (``q``/``v`` and ``q_nav``/``v_nav``).
"""

from __future__ import annotations

import numpy as np

from sff.plant.actuators import NAVIGATION_STREAM, follower_rng
from sff.plant.settings import FollowerSettings


class Navigation:
    def __init__(self, followers: tuple[FollowerSettings, ...], seed: int) -> None:
        nav = [f.navigation for f in followers]
        n = len(followers)
        self.bias = np.array([list(x.position_bias_m) + list(x.velocity_bias_m_s) for x in nav]).reshape(n, 6)
        self.noise = np.array([list(x.position_noise_m) + list(x.velocity_noise_m_s) for x in nav]).reshape(n, 6)
        self.rngs = [follower_rng(seed, f.id, NAVIGATION_STREAM) if self.noise[i].any() else None
                     for i, f in enumerate(followers)]

    def measure(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measured (q, q') of every follower for the true ones ([N, 3] each)."""
        x = np.hstack([q, v]) + self.bias
        for i, rng in enumerate(self.rngs):
            if rng is not None:
                x[i] += rng.standard_normal(6) * self.noise[i]
        return x[:, :3].copy(), x[:, 3:].copy()
