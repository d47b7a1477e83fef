# @package _global_
# A second reading of the task under which exploration can find the target
# (docs/experiments/traditional.md says why the paper reading gives a traditional agent no chance).
# The same for every variant: `python -m dynarm.train task=DynArmEnv1 reading=reachable variant=...`.
reading: reachable
task:
  reward:
    avoid: bounded             # staying clear costs nothing: R_avoid is 0 beyond d_b
  start:
    # Tip at (1.00, -0.65, 0.40): 0.158 m clear of the cylinders, 0.114 m above the table
    # (`python -m dynarm.tools.find_start --tip 1.00 -0.65 0.40`); the straight path to the
    # nominal target still passes 0.13 m from cylinder 0.
    q: [-0.469, 0.797, -0.469, -1.357, 1.282, 0.0]
  target:
    train_region: wide         # training targets over the workspace, some near the start
