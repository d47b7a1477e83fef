# @package _global_
# The paper's task as we first read it (docs/reading.md): the task defaults (dynarm/config.py, tasks/*.yaml), unchanged.
reading: paper
