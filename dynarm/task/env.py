"""The task env: ManiSkill's hooks, each composing the parts of :mod:`dynarm.task`."""

from __future__ import annotations

import functools
import inspect
import os
import time
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils.registration import register
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from dynarm import TASK_IDS, arm
from dynarm.agent import DynArm
from dynarm.config import ConfigError, apply_overrides, load_task_config
from dynarm.task import obs_dim, rewards, scene
from dynarm.task.kernels import StepKernels
from dynarm.task.obstacles import ObstacleMotion
from dynarm.task.scenarios import make_scenarios
from dynarm.task.placement import PLACEMENTS, between_placements
from dynarm.task.starts import TRIES, first_clear
from dynarm.task.targets import wide_targets

# ``python -m dynarm.bench startup`` names a file here: the first step of the process writes
# its time.monotonic() (a clock shared by all processes) into it, once.
_STARTUP_MARK = os.environ.get("DYNARM_STARTUP_MARK")

# ManiSkill's own keywords; every other keyword is a task parameter.
_MANISKILL_KEYS = set(inspect.signature(BaseEnv.__init__).parameters) - {"self"}


class DynArmEnv(BaseEnv):
    """
    **Task Description:**
    The paper's 6-DOF welding arm (:mod:`dynarm.arm`) starts with its torch tip beyond two
    upright cylinders (diameter 0.15 m, height 0.3 m, standing on a table whose top is at
    z = 0.15) and must bring the tip within ``reward.eta`` of a target on the plane
    z = 0.30 without touching a cylinder or the table.

    **Observation** (task parameter ``observation``): ``paper``, 12 numbers (paper eq. 5),
    ``[q (6, rad), p_e - p_target (3, m), d_tar (m), d_obs (m), collision (0/1)]``;
    ``extended`` adds each obstacle's centre relative to the tip (6, m) and its velocity
    (6, m/s): the paper's state cannot see where a moving obstacle is.

    **Action:** ``a in [-1, 1]^6`` (clipped), joint velocities ``a * a_max`` rad/s,
    executed as :mod:`dynarm.task.guidance` says (traditional, or guided by the IK
    velocity ``qdot_inv`` with ``guidance=true``); the next configuration is tracked by a
    stiff PD drive. ``rate`` is set by the trainer (:meth:`set_rate`).

    **Randomizations:**
    - training (``reset()``): target uniform around the nominal one, or over a wide box
      clear of the cylinders (``target.train_region``, :mod:`dynarm.task.targets`); start
      joints perturbed uniformly by ``start.train_half_range``, redrawn until clear
      (:mod:`dynarm.task.starts`); the cylinders at their nominal centres, or anywhere near
      the path to the target (``obstacles.train_placement``, :mod:`dynarm.task.placement`);
      in DynArmEnv2 each cylinder random-walks in a box around its initial centre
      (:mod:`dynarm.task.obstacles`)
    - evaluation (``reset(options={"scenario": idx})``): the seeded scenarios of
      :mod:`dynarm.task.scenarios`, cylinders on straight lines at constant velocity

    **Success Conditions:**
    - ``success``: the tip is within ``reward.eta`` of the target, without a collision

    **Failure Conditions:**
    - ``fail`` (= ``collision``): PhysX reports a contact between an arm link and a
      cylinder or the table (separation below ``collision_margin``)

    Success or failure terminates the episode; ``truncated`` at ``max_episode_steps``.
    The reward is composed from the terms of :mod:`dynarm.task.rewards` as its
    ``reward_table`` declares. Every quantity the reward uses, each reward term, ``beta``,
    ``rate``, ``qdot_inv`` and the executed ``qdot`` are returned per env in ``info``.
    """

    SUPPORTED_ROBOTS: ClassVar[list[str]] = ["dynarm"]
    SUPPORTED_OBS_MODES: ClassVar[list[str]] = ["state"]
    SUPPORTED_REWARD_MODES: ClassVar[list[str]] = ["dense", "none"]  # "none": no reward and no reward terms in info
    agent: DynArm
    TASK: str = ""

    def __init__(self, *args, robot_uids="dynarm", task_config: dict | None = None, compile: bool = False, **kwargs):
        """``compile``: fuse the per-step math with torch.compile (:mod:`dynarm.task.kernels`);
        the trainer turns it on, a plain ``gym.make`` leaves it off (no compile wait)."""
        overrides = {k: kwargs.pop(k) for k in list(kwargs) if k not in _MANISKILL_KEYS}
        if task_config is not None and task_config.get("name") != self.TASK:
            raise ConfigError(f"task_config is for {task_config.get('name')!r}, not {self.TASK!r}")
        self.cfg = apply_overrides(task_config if task_config is not None else load_task_config(self.TASK), overrides)
        c = self.cfg
        self.dt = c["dt"]
        self.a_max = c["a_max"]
        self.max_episode_steps = c["max_episode_steps"]
        self.obs_dim = obs_dim(c)
        self.reward_table = rewards.reward_table(c)
        self.kernels = StepKernels(c, self.reward_table, compile=compile)
        self._rng = torch.Generator().manual_seed(0)  # episode randomization; reseeded by reset(seed=...)
        self._scenarios = functools.partial(make_scenarios, self.cfg)
        kwargs.setdefault("render_backend", "none")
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
        # PCM off: with it PhysX missed deep penetrations of the arm into a cylinder.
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
        self.table = scene.build_table(self.scene, self.cfg["table"])
        self.cylinders = scene.build_cylinders(self.scene, self.cfg["obstacles"])

    def _after_reconfigure(self, options):
        super()._after_reconfigure(options)
        n, dev, f32, o = self.num_envs, self.device, torch.float32, self.cfg["obstacles"]
        self._q_min = arm.Q_MIN.to(dev, f32)
        self._q_max = arm.Q_MAX.to(dev, f32)
        self._centres0 = torch.tensor(o["centres"], device=dev, dtype=f32).expand(n, 2, 3).clone()
        self.obstacle_motion = ObstacleMotion(self._centres0[0], n, train_speed_max=o["train_speed_max"],
                                              box_half_width=o["box_half_width"])
        self.rate = torch.ones(n, device=dev)
        self.target = torch.zeros(n, 3, device=dev)
        self._scenario = torch.full((n,), -1, device=dev, dtype=torch.long)
        self._R_hold = torch.eye(3, device=dev).expand(n, 3, 3).clone()  # tip orientation at the start
        q_start = torch.tensor(self.cfg["start"]["q"], dtype=torch.float64)[None]
        self._tip0 = arm.ee_position(arm.forward_kinematics(q_start))[0].to(dev, f32)  # where "between" paths start
        # What the step in flight executed (written by step, read by evaluate and the
        # reward; None right after a reset) and the cylinders' path over its sub-steps.
        self._executed: dict[str, torch.Tensor] | None = None
        # Joints and their FK as the last evaluate() measured them: step() reuses the
        # frames when the joints are still those (FK once per step), else recomputes.
        self._measured: tuple[torch.Tensor, torch.Tensor] | None = None
        self._obstacle_path: Any = None
        self._substep = 0
        links = [link for link in self.agent.robot.links if link.name not in ("base_link", "tcp")]
        self._contacts = scene.ArmContacts(self.scene, links, [self.table] + self.cylinders, gpu=self.gpu_sim_enabled,
                                           margin=self.cfg["collision_margin"], num_envs=n, device=dev)

    # ------------------------------------------------------------------ public knobs
    @property
    def obstacle_pos(self) -> torch.Tensor:
        """(N, 2, 3) cylinder centres now."""
        return self.obstacle_motion.pos

    @property
    def obstacle_vel(self) -> torch.Tensor:
        """(N, 2, 3) cylinder velocities (m/s) now."""
        return self.obstacle_motion.vel

    def set_rate(self, rate: float | torch.Tensor) -> None:
        """Guidance rate in [0, 1] for the next steps (the trainer's job)."""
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
        self.obstacle_motion.reset(slice(None), pos, vel.reshape(self.num_envs, 2, 3))
        scene.place_cylinders(self.cylinders, pos, self.gpu_sim_enabled)

    def use_scenarios(self, scenarios) -> None:
        """Where ``reset(options={"scenario": idx})`` takes its scenarios from: a callable
        ``indices -> dict`` like :func:`~dynarm.task.scenarios.make_scenarios` (e.g. a set of
        the evaluation suite, :mod:`dynarm.task.suite`); default, the task's ``eval`` block."""
        self._scenarios = scenarios

    def rng_state(self) -> torch.Tensor:
        return self._rng.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        self._rng.set_state(state)

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng.manual_seed(int(seed if np.isscalar(seed) else seed[0]))
        obs, info = super().reset(seed=seed, options=options)
        self.get_reward(obs=obs, action=None, info=info)  # the (zero) reward terms into info, as a step's
        return obs, info

    # ------------------------------------------------------------------ episodes
    def _rand(self, *shape) -> torch.Tensor:
        """Uniform [-1, 1) from the task's own CPU generator (same draws on every backend)."""
        return (2 * torch.rand(*shape, generator=self._rng, dtype=torch.float64) - 1).to(self.device, torch.float32)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        c, k, dev = self.cfg, len(env_idx), self.device
        scenario = options.get("scenario")
        if scenario is not None:
            sc = self._scenarios(torch.as_tensor(scenario).reshape(-1).cpu())
            if sc["q0"].shape[0] != k:
                raise ValueError(f"options['scenario'] has {sc['q0'].shape[0]} indices for {k} envs being reset")
            q0 = sc["q0"].to(dev, torch.float32)
            target = sc["target"].to(dev, torch.float32)
            pos, vel = sc["obstacle_pos"].to(dev, torch.float32), sc["obstacle_vel"].to(dev, torch.float32)
            self._scenario[env_idx] = torch.as_tensor(scenario, device=dev).reshape(-1)
        else:
            pos, vel = self._centres0[env_idx].clone(), torch.zeros(k, 2, 3, device=dev)
            q_nom = torch.tensor(c["start"]["q"], device=dev)
            cand = torch.clamp(q_nom + self._rand(k, TRIES, 6) * c["start"]["train_half_range"], self._q_min, self._q_max)
            if c["obstacles"]["train_placement"] == "between":
                # The target first (a wide one clear of the nominal centres): the cylinders
                # are then placed on its path, clear of it.
                target = self._train_targets(k, pos)
                per_start = PLACEMENTS // TRIES  # placements tried with each start candidate
                pos_cand, valid = between_placements(self._rand(k, PLACEMENTS, 2, 2), self._tip0, target, c)
                share = c["obstacles"]["between_fraction"]
                if share < 1.0:  # the other episodes keep the paper's scene (no draw at 1: runs before the option replay)
                    nominal = (self._rand(k) + 1) / 2 >= share
                    pos_cand = torch.where(nominal[:, None, None, None], pos[:, None], pos_cand)
                    valid = valid | nominal[:, None]
                q0, pos = first_clear(cand.repeat(1, per_start, 1), pos_cand, q_nom, pos, c, valid=valid)
            else:
                q0, _ = first_clear(cand, pos[:, None].expand(k, TRIES, 2, 3), q_nom, pos, c)
                target = self._train_targets(k, pos)
            self._scenario[env_idx] = -1
        q0 = torch.clamp(q0, self._q_min, self._q_max)
        self.agent.robot.set_qpos(q0)
        self.agent.robot.set_qvel(torch.zeros_like(q0))
        self.target[env_idx] = target
        self.obstacle_motion.reset(env_idx, pos, vel, eval_mask=scenario is not None)
        scene.place_cylinders(self.cylinders, pos, self.gpu_sim_enabled)
        self._R_hold[env_idx] = arm.forward_kinematics(q0)[:, -1, :3, :3]
        self._executed = None

    def _train_targets(self, k: int, pos: torch.Tensor) -> torch.Tensor:
        """(k, 3) training targets: around the nominal one, or over the wide box clear of ``pos``."""
        c = self.cfg
        if c["target"]["train_region"] == "wide":
            return wide_targets((self._rand(k, TRIES, 3) + 1) / 2, pos, c)
        return torch.tensor(c["target"]["nominal"], device=self.device) + self._rand(k, 3) * torch.tensor(
            c["target"]["train_half_range"], device=self.device)

    # ------------------------------------------------------------------ stepping
    @torch.no_grad()
    def step(self, action):
        a = self._check_action(action)
        c = self.cfg
        q = self.agent.robot.get_qpos()
        measured = self._measured
        frames = measured[1] if measured is not None and torch.equal(measured[0], q) else arm.forward_kinematics(q)
        d_tar, qdot_inv, q_next, qdot = self.kernels.plan(frames, q, a, self.target, self.rate, self._R_hold,
                                                          self._q_min, self._q_max, self.obstacle_pos, self.obstacle_vel)
        self._executed = {"q": q, "action": a, "qdot_inv": qdot_inv, "qdot": qdot, "d_tar": d_tar,
                          "ee": arm.ee_position(frames)}
        if c["dynamic_obstacles"]:
            self.obstacle_motion.resample(self._rand(self.num_envs, 4))
            path = self.obstacle_motion.plan(self._sim_steps_per_control, 1.0 / self.sim_freq, fold=self.kernels.fold)
            self._obstacle_path = path if self.gpu_sim_enabled else path[0].tolist()
            self._substep = 0
        obs, reward, terminated, _, info = super().step(q_next)
        truncated = self.elapsed_steps >= self.max_episode_steps
        info["terminated"], info["truncated"] = terminated, truncated
        global _STARTUP_MARK
        if _STARTUP_MARK:
            with open(_STARTUP_MARK, "w") as f:
                f.write(repr(time.monotonic()))
            _STARTUP_MARK = None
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

    def _before_simulation_step(self):
        if not self.cfg["dynamic_obstacles"]:
            return
        k = self._substep
        self._substep += 1
        centres = self._obstacle_path[:, k] if self.gpu_sim_enabled else self._obstacle_path[k]
        scene.drive_cylinders(self.scene, self.cylinders, centres, self.gpu_sim_enabled)

    # ------------------------------------------------------------------ state, reward, observation
    @torch.no_grad()
    def evaluate(self) -> dict:
        """The state after the step (or the reset) and the success / fail flags."""
        q_next = self.agent.robot.get_qpos()
        frames, ee, d_tar, d_obs = self.kernels.measure(q_next, self.target, self.obstacle_pos)
        self._measured = (q_next, frames)
        executed = self._executed
        if executed is None:  # a reset: no physics step yet, no contacts to read
            collision = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        else:
            collision = self._contacts()
        success = (d_tar < self.cfg["reward"]["eta"]) & ~collision
        info: dict[str, Any] = {
            "success": success, "fail": collision, "collision": collision, "ee_pos": ee,
            "target_pos": self.target.clone(), "obstacle_pos": self.obstacle_pos.clone(),
            "obstacle_vel": self.obstacle_vel.clone(), "d_tar": d_tar, "d_obs": d_obs, "rate": self.rate.clone(),
            "scenario": self._scenario.clone(), "q_next": q_next,
        }
        if executed is None:
            zeros6 = torch.zeros(self.num_envs, 6, device=self.device)
            info.update(q=q_next, action=zeros6, qdot_inv=zeros6, qdot=zeros6)
        else:
            info.update(q=executed["q"], action=executed["action"], qdot_inv=executed["qdot_inv"], qdot=executed["qdot"])
        return info

    @torch.no_grad()
    def compute_dense_reward(self, obs, action, info):
        """Each reward term, ``beta`` and the totals of :func:`~dynarm.task.rewards.with_totals`
        into ``info``; returns the composition by :attr:`reward_table`."""
        if self._executed is None:  # a reset: nothing earned yet, beta of the start
            terms = rewards.terms({**info, "ee_prev": info["ee_pos"]}, info["d_tar"], self.cfg["reward"])
            terms.update({k: torch.zeros_like(terms[k]) for k in rewards.TERM_NAMES})
            terms = rewards.with_totals(terms, self.reward_table)
        else:
            terms = self.kernels.reward(self._executed["d_tar"], info["d_tar"], info["d_obs"], info["success"],
                                        info["collision"], info["qdot"], self._executed["ee"], info["ee_pos"],
                                        info["action"])
        info.update(terms)
        return info[rewards.REWARD]

    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        if info is None:
            info = self.get_info()
        parts = [info["q_next"], info["ee_pos"] - info["target_pos"], info["d_tar"][:, None], info["d_obs"][:, None],
                 info["collision"][:, None].float()]
        if self.cfg["observation"] == "extended":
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


class DynArmEnv1(DynArmEnv):
    __doc__ = "DynArmEnv1: static obstacles.\n" + (DynArmEnv.__doc__ or "")
    TASK = "DynArmEnv1"


class DynArmEnv2(DynArmEnv):
    __doc__ = "DynArmEnv2: moving obstacles.\n" + (DynArmEnv.__doc__ or "")
    TASK = "DynArmEnv2"


# ManiSkill's registry only: dynarm/__init__.py registers the gymnasium ids (ManiSkill's
# register_env would register them with gymnasium a second time).
for _cls in (DynArmEnv1, DynArmEnv2):
    register(TASK_IDS[_cls.TASK], _cls, max_episode_steps=None)
