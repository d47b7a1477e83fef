"""The dynarm scene in Rerun: :class:`Scene` logs episodes — recorded ones
(:mod:`dynarm.tools.replay`, :mod:`dynarm.tools.rerun_loader`) or live ones
(:mod:`dynarm.tools.watch`) — drawing the model of :mod:`dynarm.scene_primitives` (the one the
Foxglove scene topic draws too), with the default blueprint that shows it.

* ``world/dynarm/...`` — the arm as the simulator has it: the generated URDF
  (:func:`dynarm.urdf.urdf_text`) loaded by Rerun's URDF support, one entity per link
  geometry (``visual_geometries/link{i}/visual_0`` shown, the identical
  ``collision_geometries`` hidden by the default blueprint); ``world/arm/joints/joint{i}`` —
  the joint transforms (parent link → child link frame, from the logged ``q_next``, the
  configuration *after* each step, like every other logged position) that pose them;
  ``world/arm/base`` ties the URDF's root link to the world frame (= DH frame 0);
  ``world/arm/start`` the DH frame origins of the start configuration (``q`` of step 0,
  thin grey lines);
* ``world/obstacles`` — the two cylinders at ``obstacle_pos`` (radius and height from the
  task config), ``world/obstacle_paths`` their centres' paths so far;
* ``world/target`` — the target point, ``world/target_zone`` the sphere of radius
  ``reward.eta`` around it (the success distance); ``world/ee`` the end effector,
  ``world/ee_path`` its path so far (from FK of the start configuration through every
  ``ee_pos``);
* ``world/table`` — the table top around its hole (static);
* ``plots/reward/<name>`` for every reward value a step records
  (:data:`dynarm.task.rewards.RECORDED`), ``plots/weights/{beta,rate}``,
  ``plots/distance/{d_tar,d_obs}`` — the logged scalars;
* ``episode`` — a text summary (outcome, length, return).

Time: one time point per logged step on two timelines, ``step`` (sequence) and ``sim_time``
(duration, s: the end of the step). For one episode they are the logged ``step`` and
``sim_time``; episodes shown one after another (loader, watch) continue both, so episode
``k`` starts where episode ``k-1`` ended. The default blueprint puts the 3-D view beside
the three plots. A value that is null or not finite leaves its entity empty at that time point.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import polars as pl
import rerun as rr
import rerun.blueprint as rrb
import rerun.urdf as rru
import torch

from dynarm import urdf
from dynarm.arm import forward_kinematics
from dynarm.scene_primitives import PALETTE, PATH_THICKNESS, TARGET_RADIUS, EpisodeScene, SceneGeometry
from dynarm.task.rewards import RECORDED

REWARD_TERMS = tuple(RECORDED)
WEIGHTS = ("beta", "rate")
DISTANCES = ("d_tar", "d_obs")
SCALAR_ENTITIES = (
    [f"plots/reward/{n}" for n in REWARD_TERMS]
    + [f"plots/weights/{n}" for n in WEIGHTS]
    + [f"plots/distance/{n}" for n in DISTANCES]
)
ROBOT_ENTITY = f"world/{urdf.ROBOT_NAME}"  # where Rerun's URDF support puts the links
JOINT_ENTITIES = tuple(f"world/arm/joints/{n}" for n in urdf.JOINT_NAMES)
BASE_ENTITY = "world/arm/base"
# Entities with one value per time point (tests check these).
TIMED_ENTITIES = (*JOINT_ENTITIES, "world/obstacles", "world/obstacle_paths", "world/target", "world/target_zone",
                  "world/ee", "world/ee_path", *SCALAR_ENTITIES)
STATIC_ENTITIES = ("world/table", BASE_ENTITY)
# Static for one episode; set at each episode's first time point when episodes follow each other.
EPISODE_ENTITIES = ("world/arm/start", "episode")
# What only the Rerun view draws (m): the tip as a point, the obstacles' paths, the start pose's lines.
TIP_RADIUS = 0.015
OBSTACLE_PATH_RADIUS = 0.003
START_POSE_RADIUS = 0.004


def frame_origins(q: np.ndarray) -> np.ndarray:
    """(T, 6) joints -> (T, 7, 3) origins of DH frames 0..6."""
    return forward_kinematics(torch.as_tensor(np.array(q, dtype=np.float64)))[:, :, :3, 3].numpy()


_SHAPES = {"sphere": rr.Ellipsoids3D, "cylinder": rr.Cylinders3D}  # how Rerun's URDF loader logs them


class ArmModel:
    """The generated URDF in Rerun: its link geometry logged once (static), posed per step by
    one joint transform per revolute joint, computed by Rerun's own URDF joint model."""

    def __init__(self):
        # With visuals: Rerun draws visual geometry; the URDF's visuals are its collision
        # capsules again, plus the pedestal, so the picture is the simulated model.
        self.path = urdf.write_urdf(with_visuals=True)
        # The prefix is one entity-path part ("world"): the links land under world/dynarm/.
        self.tree = rru.UrdfTree.from_file_path(self.path, "world")
        self.joints = [self.tree.get_joint_by_name(n) for n in urdf.JOINT_NAMES]
        self.root = self.tree.root_link().name

    def log_model(self, rec: rr.RecordingStream) -> None:
        self.tree.log_urdf_to_recording(rec)
        for ent, geo in self.geometries():
            if geo.tag == "capsule":
                # Rerun's URDF loader (0.41) logs a URDF capsule as Capsules3D(lengths, radii), which
                # runs from the origin to (0, 0, length); a URDF capsule is centred on its origin. So
                # every link would be drawn half its length off: centre them again (static, same entity).
                length, radius = float(geo.get("length")), float(geo.get("radius"))
                rec.log(ent, rr.Capsules3D(lengths=[length], radii=[radius], translations=[(0.0, 0.0, -length / 2)],
                                           colors=[PALETTE.arm]), static=True)
            elif geo.tag in _SHAPES:  # the shoulder sphere, the pedestal: the arm's colour too
                rec.log(ent, _SHAPES[geo.tag].from_fields(colors=[PALETTE.arm]), static=True)
        # The URDF's frames form their own tree: hang its root on the world (= DH frame 0).
        rec.log(BASE_ENTITY, rr.Transform3D(parent_frame="tf#/world", child_frame=self.root), static=True)

    def geometries(self) -> list[tuple[str, ET.Element]]:
        """(entity, URDF shape element) of every geometry the URDF draws, visual and collision."""
        out = []
        for link in ET.parse(self.path).getroot().iter("link"):
            name = link.get("name")
            for tag, paths in (("visual", self.tree.get_visual_geometry_paths(name)),
                               ("collision", self.tree.get_collision_geometry_paths(name))):
                for ent, el in zip(paths, link.findall(tag)):  # both in the URDF's order
                    out += [(ent, shape) for shape in el.findall("geometry/*")]
        return out

    def pose(self, rec: rr.RecordingStream, q) -> None:
        """Joint transforms for one configuration, at the current time."""
        for ent, joint, v in zip(JOINT_ENTITIES, self.joints, q):
            rec.log(ent, joint.compute_transform(float(v), clamp=False))

    def pose_columns(self, rec: rr.RecordingStream, times: list, q: np.ndarray) -> None:
        """Joint transforms for (T, 6) configurations at ``times`` (one call per joint)."""
        for j, (ent, joint) in enumerate(zip(JOINT_ENTITIES, self.joints)):
            rec.send_columns(ent, indexes=times, columns=joint.compute_transform_columns(q[:, j], clamp=False))


# ----------------------------------------------------------------------------------------
# the recording


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="arm, obstacles, target", origin="world",
                              # Same shapes as the visuals: drawing both only makes them flicker.
                              overrides={f"{ROBOT_ENTITY}/collision_geometries": rrb.EntityBehavior(visible=False)}),
            rrb.Vertical(
                rrb.TimeSeriesView(name="reward terms", origin="plots/reward"),
                rrb.TimeSeriesView(name="β and rate", origin="plots/weights"),
                rrb.TimeSeriesView(name="distances (m)", origin="plots/distance"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def _col(s: pl.DataFrame, name: str) -> np.ndarray:
    # Arrays come back as object arrays of rows from some polars versions: stack them.
    return np.asarray(np.stack(s[name].to_numpy()) if s[name].dtype.is_nested() else s[name].to_numpy(), float)


def _num(v) -> float:
    return float("nan") if v is None else float(v)  # null (non-finite) -> NaN: a gap in the plot


def summary_text(title: str, summary: dict | None) -> str:
    lines = [f"# {title}", ""]
    if summary:
        outcome = "success" if summary.get("success") else "collision" if summary.get("collision") else \
            "timeout" if summary.get("timeout") else "unfinished"
        lines += [f"* outcome: **{outcome}**", f"* length: {summary.get('length')} steps",
                  f"* return: {summary.get('return'):.4g}" if summary.get("return") is not None else "* return: –",
                  f"* scenario: {summary.get('scenario')}", f"* smallest d_obs: {summary.get('d_obs_min')} m"]
    else:
        lines += ["* running…"]
    return "\n".join(lines)


class Scene:
    """Logs dynarm episodes to one recording: the static context once, then episodes one after
    another, from a recorded table (:meth:`log_table`) or step by step as they run
    (:meth:`begin`, :meth:`step`, :meth:`end`).

    ``single``: the recording holds one episode, whose start pose and summary are static."""

    def __init__(self, rec: rr.RecordingStream, scene: dict, *, single: bool = False):
        self.rec, self.single = rec, single
        self.arm = ArmModel()
        self.geometry = SceneGeometry.of(scene)
        self.t0, self.step0 = 0.0, 0  # where the next episode starts on the timelines
        self.episodes = 0
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if self.geometry.table_slabs:
            centres, halves = zip(*self.geometry.table_slabs)
            rec.log("world/table", rr.Boxes3D(centers=centres, half_sizes=halves, colors=[PALETTE.table],
                                              fill_mode="solid"), static=True)
        self.arm.log_model(rec)

    # -- time

    def _set_time(self, step: int, sim_time: float) -> None:
        self.rec.set_time("step", sequence=self.step0 + int(step))
        self.rec.set_time("sim_time", duration=self.t0 + float(sim_time))

    def _advance(self, last_step: int, last_time: float) -> None:
        self.step0 += int(last_step) + 1
        self.t0 += float(last_time)
        self.episodes += 1

    # -- per episode

    def _log_start(self, q0, title: str, summary: dict | None) -> None:
        static = self.single
        self.rec.log("world/arm/start", rr.LineStrips3D([frame_origins(np.asarray([q0]))[0]],
                                                        colors=[PALETTE.start_pose], radii=START_POSE_RADIUS),
                     static=static)
        self.rec.log("episode", rr.TextDocument(summary_text(title, summary), media_type=rr.MediaType.MARKDOWN),
                     static=static)

    def _log_scene(self, ep: EpisodeScene, i: int) -> None:
        """The 3-D entities after step ``i`` of the episode (its paths up to it)."""
        geo, none = self.geometry, np.empty((0, 3))
        obs = ep.obstacles[i] if ep.obstacles_ok[i] else none
        n = len(obs)
        self.rec.log("world/obstacles", rr.Cylinders3D(lengths=[geo.obstacle_height] * n,
                                                       radii=[geo.obstacle_radius] * n, centers=obs,
                                                       colors=PALETTE.obstacles[:n],
                                                       labels=[f"obstacle {k + 1}" for k in range(n)]))
        seen = ep.obstacles[: i + 1][ep.obstacles_ok[: i + 1]]
        self.rec.log("world/obstacle_paths", rr.LineStrips3D([seen[:, k] for k in range(seen.shape[1])],
                                                             colors=PALETTE.obstacles, radii=OBSTACLE_PATH_RADIUS))
        tgt = ep.target[i : i + 1] if ep.target_ok[i] else none
        self.rec.log("world/target", rr.Points3D(tgt, radii=TARGET_RADIUS, colors=[PALETTE.target],
                                                 labels=["target"] * len(tgt)))
        zone = tgt if geo.target_zone_radius else none
        self.rec.log("world/target_zone", rr.Ellipsoids3D(centers=zone, colors=[PALETTE.target_zone],
                                                          half_sizes=[[geo.target_zone_radius] * 3] * len(zone)))
        self.rec.log("world/ee", rr.Points3D(ep.ee[i : i + 1] if ep.ee_ok[i] else none, radii=TIP_RADIUS,
                                             colors=[PALETTE.tip]))
        self.rec.log("world/ee_path", rr.LineStrips3D([ep.path_until(i)], colors=[PALETTE.tip],
                                                      radii=PATH_THICKNESS / 2))

    def log_table(self, s: pl.DataFrame, summary: dict | None, title: str) -> int:
        """Log one recorded episode (its step rows, sorted); returns the number of time points."""
        q, qn = _col(s, "q"), _col(s, "q_next")
        ep = EpisodeScene.of(q[0], qn, _col(s, "ee_pos"), _col(s, "target_pos"), _col(s, "obstacle_pos"))
        step = s["step"].to_numpy().astype(np.int64)
        sim_time = np.nan_to_num(s["sim_time"].cast(pl.Float64).to_numpy(), nan=0.0)
        self._set_time(step[0], sim_time[0])
        self._log_start(q[0], title, summary)
        for i in range(len(ep)):
            self._set_time(step[i], sim_time[i])
            self._log_scene(ep, i)
        # Columns for what has a fixed shape per time point: one call per entity.
        times = [rr.TimeColumn("step", sequence=self.step0 + step),
                 rr.TimeColumn("sim_time", duration=self.t0 + sim_time)]
        self.arm.pose_columns(self.rec, times, qn)
        for ent in SCALAR_ENTITIES:
            v = s[ent.rsplit("/", 1)[1]].cast(pl.Float64).to_numpy()
            self.rec.send_columns(ent, indexes=times, columns=rr.Scalars.columns(scalars=v))
        self._advance(step[-1], sim_time[-1])
        return len(ep)

    def begin(self, q0, title: str) -> None:
        """A live episode starts in configuration ``q0``; its steps follow."""
        self._title, self._live_q0 = title, q0
        self._live: list[dict] = []
        self._last = (0, 0.0)

    def step(self, r: dict) -> None:
        """One step record of the live episode (the fields of docs/data.md's dynarm.Step)."""
        sim_time = 0.0 if r.get("sim_time") is None else float(r["sim_time"])
        self._set_time(r["step"], sim_time)
        if not self._live:
            self._log_start(self._live_q0, self._title, None)
        self._live.append(r)
        self._log_scene(EpisodeScene.from_records(self._live, q0=self._live_q0), len(self._live) - 1)
        self.arm.pose(self.rec, r["q_next"])
        for ent in SCALAR_ENTITIES:
            self.rec.log(ent, rr.Scalars(_num(r.get(ent.rsplit("/", 1)[1]))))
        self._last = (int(r["step"]), sim_time)

    def end(self, summary: dict) -> None:
        """The live episode finished: its summary, at its last time point."""
        self._set_time(*self._last)
        self.rec.log("episode", rr.TextDocument(summary_text(self._title, summary), media_type=rr.MediaType.MARKDOWN),
                     static=self.single)
        self._advance(*self._last)


