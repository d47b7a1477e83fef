"""The paper's four variants, as the two task switches each one sets (the task keys a run
carries into its evaluation are marked in dynarm.config: ``execution_switches()``)."""

from __future__ import annotations

# variant -> (guidance, adaptive_reward): exploration guidance by IK, and the beta-blended reward.
VARIANTS: dict[str, tuple[bool, bool]] = {
    "improved": (True, True),
    "traditional": (False, False),
    "guidance_only": (True, False),
    "reward_only": (False, True),
}


def switches(variant: str) -> dict[str, bool]:
    """The task switches of ``variant`` (a key of VARIANTS)."""
    guidance, adaptive_reward = VARIANTS[variant]
    return {"guidance": guidance, "adaptive_reward": adaptive_reward}


def variant_of(guidance: bool, adaptive_reward: bool) -> str:
    """The variant that sets these two switches."""
    return next(v for v, s in VARIANTS.items() if s == (bool(guidance), bool(adaptive_reward)))
