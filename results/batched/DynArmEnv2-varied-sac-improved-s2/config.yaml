config_version: 6
variant: improved
reading: varied
seed: 2
num_envs: 1
sim_backend: physx_cpu
device: cpu
torch_threads: 1
resume: auto
progress: false
compile: true
record: true
out_dir: datasets/batched
run_dir: datasets/batched/DynArmEnv2-varied-sac-improved-s2
train:
  buffer_size: 1000000
  learning_starts: 5000
  updates_per_step: 1.0
  checkpoint_every: 100
  metrics_every: 10
eval:
  trials: 500
  task: DynArmEnv2
  rate: 1.0
  at_end: true
  task_config:
    name: DynArmEnv2
    dynamic_obstacles: true
    dt: 0.05
    sim_freq: 100
    a_max: 1.0
    max_episode_steps: 100
    train_episodes: 10000
    guidance: true
    adaptive_reward: true
    guide: ik
    residual_scale: 1.0
    residual_near: 0.0
    residual_scale_near: 1.0
    observation: paper
    done_outside_blend: true
    ee_only: false
    ik_orientation: none
    reward:
      delta: 0.1
      rho: 2.0
      avoid: paper
      eta: 0.05
      d_b: 0.2
      k_o: 5.0
      success_bonus: 30.0
      collision_penalty: -15.0
      detour: 0.0
      step_cost: 0.0
      action_cost: 0.0
    ik:
      gain: 3.0
      v_max: 1.0
      damping: 0.05
      w_max: 1.0
    table:
      top_z: 0.15
      thickness: 0.05
      x:
      - -0.7
      - 1.7
      y:
      - -1.3
      - 0.9
      hole_half_width: 0.3
    obstacles:
      radius: 0.075
      height: 0.3
      centres:
      - - 0.9
        - -0.4
        - 0.3
      - - 1.05
        - -0.3
        - 0.3
      train_speed_max: 0.15
      box_half_width: 0.15
      train_placement: nominal
      between_at:
      - 0.2
      - 0.8
      between_offset: 0.25
      between_fraction: 1.0
    target:
      nominal:
      - 0.1
      - -0.35
      - 0.3
      train_half_range:
      - 0.05
      - 0.05
      - 0.0
      train_region: nominal
      wide_box:
      - - 0.1
        - -0.75
        - 0.25
      - - 1.1
        - 0.0
        - 0.5
      wide_clearance: 0.05
    start:
      q:
      - -0.338
      - 0.871
      - -0.454
      - -1.369
      - 1.273
      - 0.0
      train_half_range: 0.05
      min_clearance: 0.01
    eval:
      scenario_seed: 20250416
      start_half_range: 0.05
      target_half_range:
      - 0.05
      - 0.05
      - 0.0
      obstacle_offset: 0.05
      speed:
      - 0.03
      - 0.15
    collision_margin: 0.001
task:
  name: DynArmEnv2
  dynamic_obstacles: true
  dt: 0.05
  sim_freq: 100
  a_max: 1.0
  max_episode_steps: 100
  train_episodes: 10000
  guidance: true
  adaptive_reward: true
  guide: ik
  residual_scale: 1.0
  residual_near: 0.0
  residual_scale_near: 1.0
  observation: paper
  done_outside_blend: true
  ee_only: false
  ik_orientation: none
  reward:
    delta: 0.1
    rho: 2.0
    avoid: paper
    eta: 0.05
    d_b: 0.2
    k_o: 5.0
    success_bonus: 30.0
    collision_penalty: -15.0
    detour: 0.0
    step_cost: 0.0
    action_cost: 0.0
  ik:
    gain: 3.0
    v_max: 1.0
    damping: 0.05
    w_max: 1.0
  table:
    top_z: 0.15
    thickness: 0.05
    x:
    - -0.7
    - 1.7
    y:
    - -1.3
    - 0.9
    hole_half_width: 0.3
  obstacles:
    radius: 0.075
    height: 0.3
    centres:
    - - 0.9
      - -0.4
      - 0.3
    - - 1.05
      - -0.3
      - 0.3
    train_speed_max: 0.15
    box_half_width: 0.15
    train_placement: between
    between_at:
    - 0.2
    - 0.8
    between_offset: 0.25
    between_fraction: 0.5
  target:
    nominal:
    - 0.1
    - -0.35
    - 0.3
    train_half_range:
    - 0.05
    - 0.05
    - 0.0
    train_region: wide
    wide_box:
    - - 0.1
      - -0.75
      - 0.25
    - - 1.1
      - 0.0
      - 0.5
    wide_clearance: 0.05
  start:
    q:
    - -0.338
    - 0.871
    - -0.454
    - -1.369
    - 1.273
    - 0.0
    train_half_range: 0.25
    min_clearance: 0.01
  eval:
    scenario_seed: 20250416
    start_half_range: 0.05
    target_half_range:
    - 0.05
    - 0.05
    - 0.0
    obstacle_offset: 0.05
    speed:
    - 0.03
    - 0.15
  collision_margin: 0.001
algo:
  name: sac
  hidden:
  - 256
  - 256
  actor_lr: 0.0003
  critic_lr: 0.0003
  alpha_lr: 0.0003
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  init_alpha: 1.0
  autotune: true
  target_entropy: null
  policy_frequency: 1
  critic_layer_norm: false
episodes: 10000
