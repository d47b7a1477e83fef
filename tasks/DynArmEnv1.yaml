# DynArmEnv1: reach the target past two static cylinders.
# The base task: every parameter, its default and what it means is in dynarm/config.py
# (TaskConfig); a line here sets a parameter for this task only, e.g. `reward: {delta: 0.15}`.
# `python -m dynarm.train task=DynArmEnv1 task.<key>=...` or gym.make("DynArmEnv1-v1", <key>=...)
# override them for one run. Lengths in m, angles in rad, time in s.
name: DynArmEnv1
