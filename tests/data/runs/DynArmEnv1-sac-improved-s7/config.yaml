task:
  name: DynArmEnv1
  dynamic_obstacles: false
  dt: 0.05
  sim_freq: 100
  a_max: 1.0
  max_episode_steps: 100
  train_episodes: 5000
  guidance: true
  adaptive_reward: true
  observation: paper
  done_outside_blend: false
  ee_only: false
  ik_orientation: none
  reward:
    delta: 0.1
    rho: 2.0
    eta: 0.05
    d_b: 0.2
    k_o: 5.0
    success_bonus: 30.0
    collision_penalty: -15.0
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
  target:
    nominal:
    - 0.1
    - -0.35
    - 0.3
    train_half_range:
    - 0.05
    - 0.05
    - 0.0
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
variant: improved
seed: 7
episodes: 5000
num_envs: 1
sim_backend: physx_cpu
device: cpu
torch_threads: 1
out_dir: /work/main/datasets/issue10-before
run_dir: /work/main/datasets/issue10-before/DynArmEnv1-sac-improved-s7
resume: false
progress: false
train:
  buffer_size: 1000000
  learning_starts: 5000
  updates_per_step: 0.5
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
    observation: paper
    done_outside_blend: false
    ee_only: false
    ik_orientation: none
    reward:
      delta: 0.1
      rho: 2.0
      eta: 0.05
      d_b: 0.2
      k_o: 5.0
      success_bonus: 30.0
      collision_penalty: -15.0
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
    target:
      nominal:
      - 0.1
      - -0.35
      - 0.3
      train_half_range:
      - 0.05
      - 0.05
      - 0.0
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
