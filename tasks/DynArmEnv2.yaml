# DynArmEnv2: reach the target while two cylinders move.
# The base task (dynarm/config.py, TaskConfig: every parameter and what it means) with these
# values; a line here sets another parameter for this task only.
# `python -m dynarm.train task=DynArmEnv2 task.<key>=...` or gym.make("DynArmEnv2-v1", <key>=...)
# override them for one run.
name: DynArmEnv2
dynamic_obstacles: true       # false in DynArmEnv1
train_episodes: 10000         # the paper's training budget; the trainer's default `episodes`
