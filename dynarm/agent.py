"""The DH arm as a ManiSkill agent (uid ``dynarm``).

The URDF is generated from :mod:`dynarm.arm` when the articulation is first loaded, with
visuals only if the scene can render. One controller: a stiff joint-position PD drive
(gravity balanced) that tracks the ``q_{t+1}`` the task computes each control step. The target is set once
per control step (interpolating it over the sub-steps cost 0.4 ms a step on the CPU);
the physics still sweeps the arm continuously between the two configurations.
"""

from __future__ import annotations

import numpy as np
import sapien
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import PDJointPosControllerConfig
from mani_skill.agents.registration import register_agent

from dynarm import arm, urdf


@register_agent()
class DynArm(BaseAgent):
    uid = "dynarm"
    urdf_path = None  # set in _load_articulation: depends on whether the scene renders
    fix_root_link = True
    disable_self_collisions = True  # the SRDF also lists every pair; self-collision is not part of the task
    keyframes = dict(zeros=Keyframe(qpos=np.zeros(6), pose=sapien.Pose()))
    joint_names = list(urdf.JOINT_NAMES)
    ee_link_name = "tcp"
    # The executed step q + qdot dt must be where the arm is one control step later. A
    # position drive lags a moving target by about qdot * damping / stiffness: 1e6 / 2e4
    # left 4e-3 rad; 1e7 / 2e4 tracks to 1e-6 rad away from contacts (tests/test_task.py).
    stiffness = 1e7
    damping = 2e4
    force_limit = 1e6

    def _load_articulation(self, initial_pose=None):
        self.urdf_path = str(urdf.write_urdf(with_visuals=self.scene.can_render()))
        super()._load_articulation(initial_pose)

    @property
    def _controller_configs(self):
        pd_joint_pos = PDJointPosControllerConfig(
            self.joint_names,
            lower=arm.Q_MIN.tolist(),
            upper=arm.Q_MAX.tolist(),
            stiffness=self.stiffness,
            damping=self.damping,
            force_limit=self.force_limit,
            normalize_action=False,
        )
        return dict(pd_joint_pos=dict(arm=pd_joint_pos, balance_passive_force=True))

    def _after_init(self):
        self.tcp = self.robot.links_map[self.ee_link_name]
