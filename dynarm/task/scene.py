"""The SAPIEN scene of the task: building the table and the cylinders, moving the
cylinders, and reading arm contacts from PhysX.

Actors are built by hand: ManiSkill's ``actors.build_*`` helpers create render
materials, which fail without a render device. Visual shapes only when the scene can
render. The table's boxes come from :func:`dynarm.task.geometry.table_slabs`, as the
replay draws them.
"""

from __future__ import annotations

import math

import sapien
import torch

from dynarm.task.geometry import table_slabs

# An upright cylinder: SAPIEN's cylinder axis is x; turn it onto z.
_X_TO_Z = sapien.Pose(q=[math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0])


def build_table(scene, table: dict):
    """The static table top (its slabs around the opening at the base)."""
    render = scene.can_render()
    b = scene.create_actor_builder()
    for centre, half in table_slabs(table):
        pose = sapien.Pose(list(centre))
        b.add_box_collision(pose, list(half))
        if render:
            b.add_box_visual(pose, list(half))
    b.initial_pose = sapien.Pose()
    return b.build_static(name="table")


def build_cylinders(scene, obstacles: dict) -> list:
    """The two upright kinematic cylinders, at their configured centres."""
    render = scene.can_render()
    actors = []
    for i, centre in enumerate(obstacles["centres"]):
        b = scene.create_actor_builder()
        b.add_cylinder_collision(_X_TO_Z, obstacles["radius"], obstacles["height"] / 2)
        if render:
            b.add_cylinder_visual(_X_TO_Z, obstacles["radius"], obstacles["height"] / 2)
        b.initial_pose = sapien.Pose(centre)
        actors.append(b.build_kinematic(name=f"obstacle{i}"))
    return actors


def place_cylinders(actors: list, pos: torch.Tensor, gpu: bool) -> None:
    """Teleport the cylinders to ``pos`` (K, 2, 3) (K = envs being reset, on GPU:
    ManiSkill writes only those) and hold them there as their kinematic target."""
    for i, actor in enumerate(actors):
        if gpu:
            actor.set_pose(_pose7(pos[:, i]))
        else:
            pose = sapien.Pose(pos[0, i].tolist())
            actor.set_pose(pose)
            actor._bodies[0].kinematic_target = pose


def drive_cylinders(scene, actors: list, centres, gpu: bool) -> None:
    """Kinematic targets for the coming physics step (not teleports, so PhysX sweeps the
    cylinders and reports contacts): ``centres`` (N, 2, 3) on GPU, [[x, y, z]] * 2 lists
    on the CPU (one env; lists are what sapien.Pose takes fastest)."""
    if gpu:
        for i, actor in enumerate(actors):
            actor.set_pose(_pose7(centres[:, i]))  # written to the GPU body buffer ...
        scene.px.gpu_apply_rigid_dynamic_data()  # ... and applied here
    else:
        for i, actor in enumerate(actors):
            actor._bodies[0].kinematic_target = sapien.Pose(centres[i])


def _pose7(p: torch.Tensor) -> torch.Tensor:
    """(N, 3) positions -> (N, 7) poses (p, identity quaternion wxyz) for GPU actors."""
    q = torch.zeros(p.shape[0], 4, device=p.device, dtype=p.dtype)
    q[:, 0] = 1
    return torch.cat([p, q], dim=-1)


class ArmContacts:
    """Reads, after a physics step, where an arm link touches the table or a cylinder."""

    def __init__(self, scene, arm_links: list, others: list, *, gpu: bool, margin: float, num_envs: int, device):
        self.scene, self.gpu, self.margin, self.num_envs, self.device = scene, gpu, margin, num_envs, device
        self._links, self._others = arm_links, others
        self._query = None  # GPU: created on first use (after the GPU simulation is initialized)
        if not gpu:
            self._arm_names = {link._objs[0].entity.name for link in arm_links}
            self._other_names = {a._objs[0].name for a in others}

    def __call__(self) -> torch.Tensor:
        """(N,) True where PhysX reports such a contact (CPU: separation below ``margin``)."""
        if self.gpu:
            px = self.scene.px
            if self._query is None:
                pairs = [bp for link in self._links for other in self._others for bp in zip(link._bodies, other._bodies)]
                self._query = px.gpu_create_contact_pair_impulse_query(pairs)
            px.gpu_query_contact_pair_impulses(self._query)
            imp = self._query.cuda_impulses.torch().reshape(-1, self.num_envs, 3)
            return imp.norm(dim=-1).amax(dim=0) > 0
        # CPU: one pass over the contact list (about 25 µs) instead of a query per link pair.
        arm_names, other_names = self._arm_names, self._other_names
        hit = False
        for contact in self.scene.px.get_contacts():
            n0, n1 = contact.bodies[0].entity.name, contact.bodies[1].entity.name
            arm_pair = (n0 in arm_names and n1 in other_names) or (n1 in arm_names and n0 in other_names)
            if arm_pair and any(p.separation < self.margin for p in contact.points):
                hit = True
                break
        return torch.tensor([hit], device=self.device)
