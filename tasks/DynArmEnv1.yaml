# DynArmEnv1: reach the target past two static cylinders.
# Every task parameter lives here; `python -m dynarm.train task=DynArmEnv2 task.<key>=...`
# or gym.make("DynArmEnv2-v1", <key>=...) override them. Lengths in m, angles in rad, time in s.
name: DynArmEnv1
dynamic_obstacles: false       # true in DynArmEnv2

# Control: the policy's action a in [-1,1]^6 scales to joint velocities a * a_max.
dt: 0.05                       # control period (s); physics runs at sim_freq
sim_freq: 100
a_max: 1.0                     # rad/s per joint
max_episode_steps: 100         # truncation (counts as failure)
train_episodes: 5000           # the paper's training budget; the trainer's default `episodes`

# Switches: the four variants are combinations of the first two.
guidance: true                 # IK-guided execution (paper eqs. 15-17)
adaptive_reward: true          # beta-blended reward (paper eqs. 13-14)
guide: ik                      # what guided execution blends the action with: ik (the paper) | field (the
                               # potential field) | residual (the field kept at test time, the action added)
observation: paper             # paper (12 numbers) | extended (+ obstacles rel. to the tip, + their velocities)
done_outside_blend: false      # true: R_done added outside the beta blend
ee_only: false                 # true: d_obs from the torch tip only, not the whole arm
ik_orientation: none           # none (3x6 position DLS) | hold (6x6, hold the start orientation)

reward:
  delta: 0.1                   # δ: R_target amplification radius and guidance slow-down radius
  rho: 2.0                     # ρ: R_avoid exponent
  avoid: paper                 # paper: R_avoid = -1/(1+d_obs)^ρ everywhere | bounded: rescaled to 0 at d_b, 0 beyond
  eta: 0.05                    # η: success radius
  d_b: 0.2                     # d_b: beta's mid-point distance
  k_o: 5.0                     # k_o: beta's steepness
  success_bonus: 30.0
  collision_penalty: -15.0

ik:                            # qdot_inv: damped least squares toward the target
  gain: 3.0                    # 1/s: Cartesian velocity = gain * position error ...
  v_max: 1.0                   # ... bounded to v_max (m/s)
  damping: 0.05                # λ of (J J^T + λ² I)
  w_max: 1.0                   # rad/s bound on the orientation term (ik_orientation=hold)

table:
  top_z: 0.15                  # the arm may not pass through it: a collision
  thickness: 0.05
  x: [-0.7, 1.7]
  y: [-1.3, 0.9]
  hole_half_width: 0.3         # square opening around the base axis for the pedestal (contains the 0.3 m clearance)

obstacles:
  radius: 0.075                # diameter 0.15
  height: 0.3
  centres: [[0.90, -0.40, 0.30], [1.05, -0.30, 0.30]]
  train_speed_max: 0.15        # training: velocity resampled every control step, speed U[0, this]
  box_half_width: 0.15         # training: each obstacle stays within ± this (x, y) of its initial centre, reflecting at the walls
  train_placement: nominal     # training: nominal (at the centres above) | between (anywhere near the path to the target)
  between_at: [0.2, 0.8]       # between: fraction along the straight start-tip -> target path ...
  between_offset: 0.25         # ... and up to this far (m) to either side of it
  between_fraction: 1.0        # between: the share of episodes placed so (the rest: nominal)

target:
  nominal: [0.10, -0.35, 0.30]
  train_half_range: [0.05, 0.05, 0.0]   # training: uniform around nominal, per axis
  train_region: nominal        # nominal (the line above) | wide: uniform in wide_box instead, clear of the cylinders
  wide_box: [[0.10, -0.75, 0.25], [1.10, 0.00, 0.50]]   # [low, high] corners (m) of the wide training targets
  wide_clearance: 0.05         # wide targets this far (m) from a cylinder's surface (and its training box, if moving)

start:
  # Torch tip at (1.10, -0.52, 0.30), beyond the obstacles from the target (the straight path to the
  # nominal target passes 0.085 m from obstacle 0's centre); found by
  # `python -m tools.find_start --tip 1.10 -0.52 0.30`: 0.028 m clear of the obstacles, 0.022 m of the
  # table, 0.2 rad from the nearest joint limit (joint 6 turns the torch about its own axis: set to 0).
  q: [-0.338, 0.871, -0.454, -1.369, 1.273, 0.0]
  train_half_range: 0.05       # training: uniform per-joint perturbation ...
  min_clearance: 0.01          # ... redrawn (up to 16 times, then the nominal q) until the arm is this far from obstacles and table

eval:                          # fixed seeded scenarios: scenario_seed + index -> the same scenario everywhere
  scenario_seed: 20250416
  start_half_range: 0.05       # per joint
  target_half_range: [0.05, 0.05, 0.0]
  obstacle_offset: 0.05        # initial centre: nominal ± this in x and y
  speed: [0.03, 0.15]          # constant speed U[lo, hi] m/s along a uniform direction (0 in DynArmEnv1)

collision_margin: 0.001        # a PhysX contact with separation below this counts as collision
