"""dynarm: a 6-DOF arm learns to reach a target among moving obstacles (Yan et al. 2025).

Importing the package registers the ManiSkill agent ``dynarm`` and the tasks
``DynArmEnv1-v1`` / ``DynArmEnv2-v1`` with gymnasium.
"""

import warnings

# SAPIEN warns at import that no system Vulkan exists; dynarm never renders unless a device is present.
warnings.filterwarnings("ignore", message="Failed to find system libvulkan")

from dynarm import agent as _agent  # noqa: E402,F401  (registers the agent)
from dynarm import envs as _envs  # noqa: E402,F401  (registers the tasks)

__version__ = "0.1.0"
