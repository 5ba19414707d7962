"""Start-up checks of a scenario against the paper's assumptions; they warn, never refuse.

Running outside the theorems' conditions is the experiment, so these are warnings: they are
printed by the launcher and recorded in summary.json ("warnings").
"""

from __future__ import annotations

from scenarios.model import build_link_model, directed_links
from scenarios.schema import Scenario


def delay_rate_bound(scenario: Scenario, sender: int, receiver: int) -> float:
    """h_ij of Remark 3: a bound on dT_ij/dt for the link's imposed delay (inf for jitter)."""
    model = build_link_model(scenario, sender, receiver)
    rate = model.delay.max_rate * model.delay_scale
    return rate if model.reorder_p == 0.0 else float("inf")


def scenario_warnings(scenario: Scenario) -> list[str]:
    warnings: list[str] = []
    rates = {link: delay_rate_bound(scenario, *link) for link in directed_links(scenario)}
    for (j, i), h in sorted(rates.items()):
        if h >= 1.0:
            warnings.append(
                f"Remark 3: the delay on link {j}->{i} changes at a rate up to {h:.3g} >= 1 "
                f"(T_ij' <= h_ij < 1 does not hold; random jitter and reordering have no bound)"
            )
    delayed = [link for link in directed_links(scenario) if not build_link_model(scenario, *link).is_ideal]
    law = scenario.controller.law
    if law == "nftsm-cnn" and delayed:
        warnings.append(
            f"law (14) assumes instantaneous exchange, but {len(delayed)} link(s) delay, lose or partition "
            f"messages; Theorems 1-2 do not cover this run (law (43) is the paper's answer)"
        )
    if law == "nftsm-cnn-delay":
        rho_i = scenario.controller.rho
        for i in scenario.follower_ids:
            neighbours = scenario.neighbours(i)
            if any(rates[(j, i)] >= 1.0 for j, _ in neighbours):
                warnings.append(f"Theorem 3, follower {i}: rho_ij (1 - h_ij) >= a_ij (45) cannot hold with h_ij >= 1")
                continue
            # The smallest rho_ij allowed by rho_ij (1 - h_ij) >= a_ij, then the second condition of (45).
            rho_sum = sum(a / (1.0 - rates[(j, i)]) for j, a in neighbours)
            a_sum = sum(a for _, a in neighbours)
            if not rho_sum < 2.0 * rho_i + a_sum:
                warnings.append(
                    f"Theorem 3, follower {i}: sum_j rho_ij = {rho_sum:.4g} is not < 2 rho_i + sum_j a_ij = "
                    f"{2.0 * rho_i + a_sum:.4g} (45); increase controller.rho"
                )
    return warnings
