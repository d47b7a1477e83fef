"""DynArmEnv1 / DynArmEnv2: reach a target past two cylinders, static or moving.

**Task.** The paper's 6-DOF welding arm (:mod:`dynarm.arm`) starts with its torch tip
beyond two upright cylinders (diameter 0.15 m, height 0.3 m, standing on a table whose
top is at z = 0.15) and must bring the tip within ``eta`` of a target on the plane
z = 0.30 without touching a cylinder or the table.

**Observation** (``obs_mode=paper``, 12 numbers, paper eq. 5):
``[q (6, rad), p_e - p_target (3, m), d_tar (m), d_obs (m), collision (0/1)]``;
``extended`` adds each obstacle's centre relative to the tip (6, m) and its velocity
(6, m/s) — the paper's state cannot see where a moving obstacle is.

**Action**: ``a in [-1, 1]^6`` (clipped), joint velocities ``a * a_max`` rad/s.
Execution: traditional ``q' = q + a a_max dt``; guided (``guidance=true``, paper eqs.
15-17) ``q' = q + (qdot_inv (1 - rate) + a a_max rate) dt g`` with ``g = min(1, d_tar /
delta)``. ``q'`` is clipped to the joint limits and tracked by a stiff PD drive.
``rate`` is set by the trainer (:meth:`set_rate`) from the completed-episode count.

**Randomizations.** Training (``reset()``): target uniform around the nominal one,
start joints perturbed uniformly; in DynArmEnv2 each obstacle's horizontal velocity is
resampled every control step (uniform direction, speed U[0, train_speed_max]) inside a
box around its initial centre, reflecting at the walls. Evaluation (``reset(options=
{"scenario": idx})``): the seeded scenarios of :mod:`dynarm.scenarios`, obstacles on
straight lines at constant velocity.

**Success / failure.** ``success``: d_tar < eta; ``fail``: PhysX reports a contact
between an arm link and a cylinder or the table. Either terminates; ``truncated`` at
``max_episode_steps``.

Every quantity the reward uses, each reward term, ``beta``, ``rate``, ``qdot_inv`` and
the executed ``qdot`` are returned per env in ``info``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from dynarm import arm, geometry, rewards
from dynarm.agent import DynArm
from dynarm.config import ConfigError, load_task_config
from dynarm.scenarios import make_scenarios

OBS_DIM = {"paper": 12, "extended": 24}
# An upright cylinder: SAPIEN's cylinder axis is x; turn it onto z.
_X_TO_Z = sapien.Pose(q=[math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0])


class DynArmEnv(BaseEnv):
    SUPPORTED_ROBOTS = ["dynarm"]
    SUPPORTED_OBS_MODES = ["state"]
    SUPPORTED_REWARD_MODES = ["dense", "none"]
    agent: DynArm
    TASK: str = ""

    def __init__(self, *args, robot_uids="dynarm", task_config: dict | None = None, **kwargs):
        # ManiSkill's own keywords pass through; every other keyword is a task parameter.
        # `obs_mode` is the task's (paper | extended): ManiSkill's own obs_mode is always
        # "state" here, and passing that explicitly is accepted and ignored.
        ms_keys = set(BaseEnv.__init__.__code__.co_varnames) - {"obs_mode"}
        if kwargs.get("obs_mode") == "state":
            kwargs.pop("obs_mode")
        overrides = {k: kwargs.pop(k) for k in list(kwargs) if k not in ms_keys}
        if task_config is not None and task_config.get("name") != self.TASK:
            raise ConfigError(f"task_config is for {task_config.get('name')!r}, not {self.TASK!r}")
        base = task_config if task_config is not None else load_task_config(self.TASK)
        from dynarm.config import apply_overrides

        self.cfg = apply_overrides(base, overrides)
        c = self.cfg
        self.dt = c["dt"]
        self.a_max = c["a_max"]
        self.max_episode_steps = c["max_episode_steps"]
        self.obs_dim = OBS_DIM[c["obs_mode"]]
        self._rng = torch.Generator().manual_seed(0)  # episode randomization; reseeded by reset(seed=...)
        kwargs.setdefault("render_backend", "none")
        kwargs["obs_mode"] = "state"
        kwargs.setdefault("reward_mode", "dense")
        kwargs.setdefault("control_mode", "pd_joint_pos")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        # The policy's action space replaces the controller's (absolute joint targets).
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (arm.NUM_JOINTS,), np.float32)
        self._orig_single_action_space = self.single_action_space
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs) if self.num_envs > 1 else self.single_action_space

    # ------------------------------------------------------------------ setup
    @property
    def _default_sim_config(self):
        control_freq = round(1.0 / self.cfg["dt"])
        # PCM off: with it PhysX missed deep penetrations (PLATFORM.md).
        return SimConfig(sim_freq=self.cfg["sim_freq"], control_freq=control_freq, scene_config=SceneConfig(enable_pcm=False))

    @property
    def _default_sensor_configs(self):
        return []

    @property
    def _default_human_render_camera_configs(self):
        return []

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        c = self.cfg
        render = self.scene.can_render()
        # Actors are built by hand: ManiSkill's actors.build_* helpers create render
        # materials, which fail without a render device.
        t = c["table"]
        b = self.scene.create_actor_builder()
        h = t["hole_half_width"]
        (x0, x1), (y0, y1) = t["x"], t["y"]
        zc, hz = t["top_z"] - t["thickness"] / 2, t["thickness"] / 2
        for cx0, cx1, cy0, cy1 in ((x0, x1, h, y1), (x0, x1, y0, -h), (x0, -h, -h, h), (h, x1, -h, h)):
            pose = sapien.Pose([(cx0 + cx1) / 2, (cy0 + cy1) / 2, zc])
            half = [(cx1 - cx0) / 2, (cy1 - cy0) / 2, hz]
            b.add_box_collision(pose, half)
            if render:
                b.add_box_visual(pose, half)
        b.initial_pose = sapien.Pose()
        self.table = b.build_static(name="table")
        o = c["obstacles"]
        self.obstacles = []
        for i, centre in enumerate(o["centres"]):
            b = self.scene.create_actor_builder()
            b.add_cylinder_collision(_X_TO_Z, o["radius"], o["height"] / 2)
            if render:
                b.add_cylinder_visual(_X_TO_Z, o["radius"], o["height"] / 2)
            b.initial_pose = sapien.Pose(centre)
            self.obstacles.append(b.build_kinematic(name=f"obstacle{i}"))

    def _after_reconfigure(self, options):
        super()._after_reconfigure(options)
        n, dev = self.num_envs, self.device
        f32 = torch.float32
        self._q_min = arm.Q_MIN.to(dev, f32)
        self._q_max = arm.Q_MAX.to(dev, f32)
        self._radii = arm.CAPSULE_RADII.to(dev, f32)
        self._centres0 = torch.tensor(self.cfg["obstacles"]["centres"], device=dev, dtype=f32).expand(n, 2, 3).clone()
        self.rate = torch.ones(n, device=dev)
        self.target = torch.zeros(n, 3, device=dev)
        self.obstacle_pos = self._centres0.clone()
        self.obstacle_vel = torch.zeros(n, 2, 3, device=dev)
        self._obstacle_origin = self._centres0.clone()  # centre of the training bounding box
        self._scenario = torch.full((n,), -1, device=dev, dtype=torch.long)
        self._eval_mode = torch.zeros(n, device=dev, dtype=torch.bool)
        self._d_tar_prev = torch.zeros(n, device=dev)
        self._R_hold = torch.eye(3, device=dev).expand(n, 3, 3).clone()
        self._pending: dict[str, torch.Tensor] | None = None
        self._substep = 0
        self._contact_query = None
        links = [l for l in self.agent.robot.links if l.name not in ("base_link", "tcp")]
        self._arm_links = links
        others = [self.table] + self.obstacles
        if not self.gpu_sim_enabled:
            self._arm_names = {l._objs[0].entity.name for l in links}
            self._other_names = {a._objs[0].name for a in others}

    # ------------------------------------------------------------------ public knobs
    def set_rate(self, rate: float | torch.Tensor) -> None:
        """Guidance rate in [0, 1] for the next steps (the trainer's job, SPEC §3)."""
        rate = torch.as_tensor(rate, dtype=torch.float32, device=self.device)
        if torch.any(~torch.isfinite(rate)) or torch.any((rate < 0) | (rate > 1)):
            raise ValueError(f"rate must be in [0, 1], got {rate.tolist()}")
        self.rate = rate.expand(self.num_envs).clone()

    def set_obstacles(self, pos: torch.Tensor, vel: torch.Tensor | None = None) -> None:
        """Place the two cylinders now: ``pos`` (N, 2, 3) centres, ``vel`` (N, 2, 3) m/s.

        For scripted scenes and tests; the next ``step`` moves them on from here (training
        envs of DynArmEnv2 still resample their velocity every step).
        """
        pos = torch.as_tensor(pos, dtype=torch.float32, device=self.device).reshape(self.num_envs, 2, 3)
        vel = torch.zeros_like(pos) if vel is None else torch.as_tensor(vel, dtype=torch.float32, device=self.device)
        self.obstacle_pos[:] = pos
        self.obstacle_vel[:] = vel.reshape(self.num_envs, 2, 3)
        self._obstacle_origin[:] = pos
        self._place_obstacle_actors(pos)

    def _place_obstacle_actors(self, pos: torch.Tensor) -> None:
        """Teleport the cylinder actors to ``pos`` (K, 2, 3) (K = envs being reset, on GPU:
        ManiSkill writes only those) and hold them there as their kinematic target."""
        for i, actor in enumerate(self.obstacles):
            if self.gpu_sim_enabled:
                actor.set_pose(_pose7(pos[:, i]))
            else:
                pose = sapien.Pose(pos[0, i].tolist())
                actor.set_pose(pose)
                actor._bodies[0].kinematic_target = pose

    def rng_state(self) -> torch.Tensor:
        return self._rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self._rng.set_state(state)

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng.manual_seed(int(seed if np.isscalar(seed) else seed[0]))
        return super().reset(seed=seed, options=options)

    # ------------------------------------------------------------------ episodes
    def _rand(self, *shape) -> torch.Tensor:
        """Uniform [-1, 1) from the task's own CPU generator (same draws on every backend)."""
        return (2 * torch.rand(*shape, generator=self._rng, dtype=torch.float64) - 1).to(self.device, torch.float32)

    def _perturbed_start(self, obstacle_pos: torch.Tensor, half_range: float) -> torch.Tensor:
        """Nominal start plus a uniform perturbation, redrawn until the arm is
        ``start.min_clearance`` clear of obstacles and table (a start in contact would end
        the episode before the policy acts). 16 candidates per env are always drawn, so the
        random stream does not depend on which are accepted; none clear -> nominal q."""
        k, tries = obstacle_pos.shape[0], 16
        q_nom = torch.tensor(self.cfg["start"]["q"], device=self.device)
        cand = q_nom + self._rand(k, tries, 6) * half_range
        cand = torch.clamp(cand, self._q_min, self._q_max)
        pos = obstacle_pos[:, None].expand(k, tries, 2, 3).reshape(-1, 2, 3)
        ok = (geometry.start_clearance(cand.reshape(-1, 6), pos, self.cfg) >= self.cfg["start"]["min_clearance"])
        ok = torch.cat([ok.view(k, tries).to(self.device), torch.ones(k, 1, dtype=torch.bool, device=self.device)], 1)
        first = torch.argmax(ok.int(), dim=1)  # first accepted candidate; index `tries` = nominal
        cand = torch.cat([cand, q_nom.expand(k, 1, 6)], dim=1)
        return cand[torch.arange(k, device=self.device), first]

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        c, k, dev = self.cfg, len(env_idx), self.device
        scenario = options.get("scenario")
        if scenario is not None:
            sc = make_scenarios(c, torch.as_tensor(scenario).reshape(-1).cpu())
            if sc["q0"].shape[0] != k:
                raise ValueError(f"options['scenario'] has {sc['q0'].shape[0]} indices for {k} envs being reset")
            q0 = sc["q0"].to(dev, torch.float32)
            target = sc["target"].to(dev, torch.float32)
            pos, vel = sc["obstacle_pos"].to(dev, torch.float32), sc["obstacle_vel"].to(dev, torch.float32)
            self._scenario[env_idx] = torch.as_tensor(scenario, device=dev).reshape(-1)
            self._eval_mode[env_idx] = True
        else:
            pos, vel = self._centres0[env_idx].clone(), torch.zeros(k, 2, 3, device=dev)
            q0 = self._perturbed_start(pos, c["start"]["train_half_range"])
            target = torch.tensor(c["target"]["nominal"], device=dev) + self._rand(k, 3) * torch.tensor(
                c["target"]["train_half_range"], device=dev
            )
            self._scenario[env_idx] = -1
            self._eval_mode[env_idx] = False
        q0 = torch.clamp(q0, self._q_min, self._q_max)
        self.agent.robot.set_qpos(q0)
        self.agent.robot.set_qvel(torch.zeros_like(q0))
        self.target[env_idx] = target
        self.obstacle_pos[env_idx] = pos
        self.obstacle_vel[env_idx] = vel
        self._obstacle_origin[env_idx] = pos
        self._place_obstacle_actors(pos)
        frames = arm.forward_kinematics(q0)
        self._d_tar_prev[env_idx] = (arm.ee_position(frames) - target).norm(dim=-1)
        self._R_hold[env_idx] = frames[:, -1, :3, :3]
        self._pending = None

    # ------------------------------------------------------------------ stepping
    @torch.no_grad()
    def step(self, action):
        a = self._check_action(action)
        q = self.agent.robot.get_qpos()
        frames = self._frames  # FK of this q, computed by the last evaluate()
        c = self.cfg
        ik = c["ik"]
        qdot_inv = arm.dls_velocity(
            frames, self.target, gain=ik["gain"], v_max=ik["v_max"], damping=ik["damping"], qdot_max=self.a_max,
            orientation_target=self._R_hold if c["ik_orientation"] == "hold" else None, w_max=ik["w_max"],
        )
        qdot_policy = a * self.a_max
        if c["guidance"]:
            d_tar = (arm.ee_position(frames) - self.target).norm(dim=-1)
            g = torch.clamp(d_tar / c["reward"]["delta"], max=1.0)
            r = self.rate[:, None]
            qdot_cmd = (qdot_inv * (1 - r) + qdot_policy * r) * g[:, None]
        else:
            qdot_cmd = qdot_policy
        q_next = torch.clamp(q + qdot_cmd * self.dt, self._q_min, self._q_max)
        self._pending = dict(q=q, action=a, qdot_inv=qdot_inv, qdot=(q_next - q) / self.dt, q_target=q_next)
        if c["dynamic_obstacles"]:
            self._resample_obstacle_velocity()
            self._plan_obstacle_motion()
        obs, reward, terminated, _, info = super().step(q_next)
        truncated = self.elapsed_steps >= self.max_episode_steps
        info["terminated"], info["truncated"] = terminated, truncated
        return obs, reward, terminated, truncated, info

    def _check_action(self, action) -> torch.Tensor:
        a = torch.as_tensor(action, device=self.device, dtype=torch.float32)
        if a.shape == (arm.NUM_JOINTS,):
            a = a.expand(self.num_envs, arm.NUM_JOINTS)
        if a.shape != (self.num_envs, arm.NUM_JOINTS):
            raise ValueError(f"action must have shape ({self.num_envs}, 6) or (6,), got {tuple(a.shape)}")
        if not torch.isfinite(a).all():
            raise ValueError("action contains NaN or infinite values")
        return a.clamp(-1.0, 1.0)

    def _resample_obstacle_velocity(self):
        """Training motion: new random horizontal velocity every control step (eval envs keep theirs)."""
        u = self._rand(self.num_envs, 4)  # one draw: heading and speed of both obstacles
        heading = (u[:, :2] + 1) * math.pi
        speed = (u[:, 2:] + 1) / 2 * self.cfg["obstacles"]["train_speed_max"]
        vel = torch.stack([speed * torch.cos(heading), speed * torch.sin(heading), torch.zeros_like(speed)], dim=-1)
        self.obstacle_vel = torch.where(self._eval_mode[:, None, None], self.obstacle_vel, vel)

    def _plan_obstacle_motion(self):
        """Obstacle centres at each physics sub-step of the coming control step.

        Training envs fold the straight motion into their box (reflection at the walls is a
        triangle wave of the unfolded coordinate; an odd number of folds flips the
        velocity); evaluation envs move on their straight lines. All sub-steps at once:
        one set of tensor ops per control step instead of one per sub-step.
        """
        k = self._sim_steps_per_control
        h = 1.0 / self.sim_freq
        ticks = torch.arange(1, k + 1, device=self.device, dtype=torch.float32).view(1, k, 1, 1)
        unfolded = self.obstacle_pos[:, None] + self.obstacle_vel[:, None] * h * ticks  # (N, k, 2, 3)
        half = self.cfg["obstacles"]["box_half_width"]
        lo = self._obstacle_origin[:, None, :, :2] - half
        width = 2 * half
        if width > 0:
            u = (unfolded[..., :2] - lo) / width
            folds = torch.floor(u)
            frac = u - folds
            odd = torch.remainder(folds, 2) == 1
            folded = lo + width * torch.where(odd, 1 - frac, frac)
        else:
            folded, odd = lo.expand_as(unfolded[..., :2]), torch.zeros_like(unfolded[..., :2], dtype=torch.bool)
        train = ~self._eval_mode[:, None, None, None]
        path = unfolded.clone()
        path[..., :2] = torch.where(train, folded, unfolded[..., :2])
        flip = odd[:, -1] & train[:, 0]
        self.obstacle_vel[..., :2] = torch.where(flip, -self.obstacle_vel[..., :2], self.obstacle_vel[..., :2])
        self.obstacle_pos = path[:, -1]
        self._obstacle_path = path if self.gpu_sim_enabled else path[0].tolist()
        self._substep = 0

    def _before_simulation_step(self):
        if not self.cfg["dynamic_obstacles"]:
            return
        k = self._substep
        self._substep += 1
        # Kinematic targets (not teleports) so PhysX sweeps the obstacles and reports contacts.
        if self.gpu_sim_enabled:
            for i, actor in enumerate(self.obstacles):
                actor.set_pose(_pose7(self._obstacle_path[:, k, i]))  # written to the GPU body buffer ...
            self.scene.px.gpu_apply_rigid_dynamic_data()  # ... and applied here
        else:
            for i, actor in enumerate(self.obstacles):
                actor._bodies[0].kinematic_target = sapien.Pose(self._obstacle_path[k][i])

    # ------------------------------------------------------------------ evaluation & reward
    def _contact_collision(self) -> torch.Tensor:
        """True where PhysX reports an arm link touching a cylinder or the table."""
        if self.gpu_sim_enabled:
            if self._contact_query is None:
                pairs = [
                    bp for link in self._arm_links for other in [self.table] + self.obstacles
                    for bp in zip(link._bodies, other._bodies)
                ]
                self._contact_query = self.scene.px.gpu_create_contact_pair_impulse_query(pairs)
            self.scene.px.gpu_query_contact_pair_impulses(self._contact_query)
            imp = self._contact_query.cuda_impulses.torch().reshape(-1, self.num_envs, 3)
            return imp.norm(dim=-1).amax(dim=0) > 0
        # CPU: one pass over the contact list (≈25 µs) instead of a query per link pair.
        margin = self.cfg["collision_margin"]
        arm_names, other_names = self._arm_names, self._other_names
        hit = False
        for contact in self.scene.px.get_contacts():
            n0, n1 = contact.bodies[0].entity.name, contact.bodies[1].entity.name
            if (n0 in arm_names and n1 in other_names) or (n1 in arm_names and n0 in other_names):
                if any(p.separation < margin for p in contact.points):
                    hit = True
                    break
        return torch.tensor([hit], device=self.device)

    def _distances(self, frames: torch.Tensor) -> torch.Tensor:
        """(N, C, 2) signed surface distances of each capsule to each cylinder."""
        o = self.cfg["obstacles"]
        if self.cfg["ee_only"]:
            tip = arm.ee_position(frames)[:, None, None, :].expand(-1, 1, 2, 3)
            return geometry.segment_cylinder_distance(tip, self.obstacle_pos, o["radius"], o["height"] / 2)
        seg = arm.capsule_segments(frames)
        return geometry.arm_obstacle_distance(seg, self._radii, self.obstacle_pos, o["radius"], o["height"] / 2)

    @torch.no_grad()
    def evaluate(self) -> dict:
        c, rw = self.cfg, self.cfg["reward"]
        q = self.agent.robot.get_qpos()
        frames = arm.forward_kinematics(q)
        ee = arm.ee_position(frames)
        d_tar = (ee - self.target).norm(dim=-1)
        d_obs = self._distances(frames).flatten(1).amin(dim=1).clamp_min(0.0)
        pending = self._pending
        if pending is None:  # reset: no physics step yet, no contacts to read
            collision = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        else:
            collision = self._contact_collision()
        success = (d_tar < rw["eta"]) & ~collision
        info: dict[str, Any] = dict(
            success=success, fail=collision, collision=collision, ee_pos=ee, target_pos=self.target.clone(),
            obstacle_pos=self.obstacle_pos.clone(), obstacle_vel=self.obstacle_vel.clone(),
            d_tar=d_tar, d_obs=d_obs, rate=self.rate.clone(), scenario=self._scenario.clone(), q_next=q,
        )
        zeros6 = torch.zeros(self.num_envs, 6, device=self.device)
        if pending is None:
            info.update(q=q, action=zeros6, qdot_inv=zeros6, qdot=zeros6)
            qdot = zeros6
            d_tar_prev = d_tar
        else:
            info.update(q=pending["q"], action=pending["action"], qdot_inv=pending["qdot_inv"], qdot=pending["qdot"])
            qdot = pending["qdot"]
            d_tar_prev = self._d_tar_prev
        info["R_target"] = rewards.r_target(d_tar_prev, d_tar, rw["delta"])
        info["R_avoid"] = rewards.r_avoid(d_obs, rw["rho"])
        info["R_done"] = rewards.r_done(success, collision, rw["success_bonus"], rw["collision_penalty"])
        info["R_energy"] = rewards.r_energy(qdot)
        info["beta"] = rewards.beta(d_obs, rw["k_o"], rw["d_b"])
        if pending is None:
            for k in ("R_target", "R_avoid", "R_done", "R_energy"):
                info[k] = torch.zeros_like(info[k])
        info["R_t"] = info["R_target"] + info["R_avoid"] + info["R_done"]
        if c["adaptive_reward"]:
            b = info["beta"]
            if c["done_outside_blend"]:
                blended = b * (info["R_target"] + info["R_avoid"]) + (1 - b) * info["R_energy"] + info["R_done"]
            else:
                blended = b * info["R_t"] + (1 - b) * info["R_energy"]
            info["reward"] = blended
        else:
            info["reward"] = info["R_t"]
        self._frames = frames
        if pending is not None:
            self._d_tar_prev = d_tar
        return info

    def compute_dense_reward(self, obs, action, info):
        return info["reward"]

    def compute_normalized_dense_reward(self, obs, action, info):
        return info["reward"]

    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        if info is None:
            info = self.get_info()
        parts = [info["q_next"], info["ee_pos"] - info["target_pos"], info["d_tar"][:, None], info["d_obs"][:, None],
                 info["collision"][:, None].float()]
        if self.cfg["obs_mode"] == "extended":
            parts += [(info["obstacle_pos"] - info["ee_pos"][:, None]).flatten(1), info["obstacle_vel"].flatten(1)]
        return torch.cat(parts, dim=-1)

    def _flatten_raw_obs(self, obs):
        return obs

    @property
    def single_observation_space(self):
        return gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)

    @property
    def observation_space(self):
        # Batched like the observations themselves, (num_envs, obs_dim), as in ManiSkill.
        return gym.spaces.Box(-np.inf, np.inf, (self.num_envs, self.obs_dim), np.float32)


def _pose7(p: torch.Tensor) -> torch.Tensor:
    """(N, 3) positions -> (N, 7) poses (p, identity quaternion wxyz) for GPU actors."""
    q = torch.zeros(p.shape[0], 4, device=p.device, dtype=p.dtype)
    q[:, 0] = 1
    return torch.cat([p, q], dim=-1)


@register_env("DynArmEnv1-v1", max_episode_steps=None)
class DynArmEnv1(DynArmEnv):
    __doc__ = "DynArmEnv1: static obstacles.\n\n" + (DynArmEnv.__doc__ or "")
    TASK = "DynArmEnv1"


@register_env("DynArmEnv2-v1", max_episode_steps=None)
class DynArmEnv2(DynArmEnv):
    __doc__ = "DynArmEnv2: moving obstacles.\n\n" + (DynArmEnv.__doc__ or "")
    TASK = "DynArmEnv2"


TASK_IDS = {"DynArmEnv1": "DynArmEnv1-v1", "DynArmEnv2": "DynArmEnv2-v1"}


def make_env(task: str, *, num_envs: int = 1, sim_backend: str = "physx_cpu", **task_overrides) -> DynArmEnv:
    """The unwrapped task env (the trainer handles time limits and resets itself)."""
    if task not in TASK_IDS:
        raise ConfigError(f"unknown task {task!r}; available: {', '.join(TASK_IDS)}")
    env = gym.make(TASK_IDS[task], num_envs=num_envs, sim_backend=sim_backend, render_backend="none", **task_overrides)
    return env.unwrapped
