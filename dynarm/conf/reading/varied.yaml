# @package _global_
# The paper's task, trained on scenes that vary so that a policy learns to avoid rather than
# follow one route (docs/experiments/avoidance.md). The same for every variant:
# `python -m dynarm.train task=DynArmEnv2 reading=varied variant=...`.
reading: varied
task:
  done_outside_blend: true     # R_done after the beta blend: a collision costs the full -15, not ~-2
  obstacles:
    train_placement: between   # the cylinders start near the straight path to the target ...
    between_fraction: 0.5      # ... in half the episodes; at the paper's places in the rest
  target:
    train_region: wide         # training targets over the workspace, clear of the cylinders
  start:
    train_half_range: 0.25     # training starts perturbed by up to ±0.25 rad per joint (paper reading: 0.05)
