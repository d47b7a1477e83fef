"""The paper's four variants, as the two task switches each one sets, and the task keys
a run carries into its evaluation."""

from __future__ import annotations

# variant -> (guidance, adaptive_reward): exploration guidance by IK, and the beta-blended reward.
VARIANTS: dict[str, tuple[bool, bool]] = {
    "improved": (True, True),
    "traditional": (False, False),
    "guidance_only": (True, False),
    "reward_only": (False, True),
}

# How the agent acts and what it observes: evaluation keeps these from the run's own task,
# and takes everything else (scene, scenarios) from the evaluation task.
EXECUTION_SWITCHES = ("guidance", "adaptive_reward", "guide", "observation", "done_outside_blend", "ee_only",
                      "ik_orientation")


def switches(variant: str) -> dict[str, bool]:
    """The task switches of ``variant`` (a key of VARIANTS)."""
    guidance, adaptive_reward = VARIANTS[variant]
    return {"guidance": guidance, "adaptive_reward": adaptive_reward}


def variant_of(guidance: bool, adaptive_reward: bool) -> str:
    """The variant that sets these two switches."""
    return next(v for v, s in VARIANTS.items() if s == (bool(guidance), bool(adaptive_reward)))
