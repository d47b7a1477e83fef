hydra:
  run:
    dir: .
  sweep:
    dir: .
    subdir: .
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    root:
      level: ERROR
    disable_existing_loggers: true
  job_logging:
    version: 1
    root:
      level: ERROR
    disable_existing_loggers: true
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: null
  overrides:
    hydra:
    - hydra.mode=MULTIRUN
    task:
    - out_dir=/tmp/pytest-of-root/pytest-19/test_multirun_makes_one_run_pe0
    - task=DynArmEnv1
    - train.learning_starts=100
    - algo.batch_size=64
    - train.checkpoint_every=3
    - train.metrics_every=1
    - eval.trials=3
    - progress=false
    - episodes=2
    - eval.at_end=false
    - seed=0,1
    - variant=improved,traditional
  job:
    name: train
    chdir: false
    override_dirname: algo.batch_size=64,episodes=2,eval.at_end=false,eval.trials=3,out_dir=/tmp/pytest-of-root/pytest-19/test_multirun_makes_one_run_pe0,progress=false,seed=0,1,task=DynArmEnv1,train.checkpoint_every=3,train.learning_starts=100,train.metrics_every=1,variant=improved,traditional
    id: ???
    num: ???
    config_name: train
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/main/dynarm/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      algo: sac
      task: DynArmEnv1
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: disabled
      hydra/hydra_logging: disabled
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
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
  obs_mode: paper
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
    'y':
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
  batch_size: 64
  init_alpha: 1.0
  autotune: true
  target_entropy: null
  policy_frequency: 1
variant: improved
seed: 0
episodes: 2
num_envs: 1
sim_backend: physx_cpu
device: auto
torch_threads: 1
out_dir: /tmp/pytest-of-root/pytest-19/test_multirun_makes_one_run_pe0
run_dir: null
resume: false
progress: false
train:
  buffer_size: 1000000
  learning_starts: 100
  updates_per_step: 1.0
  checkpoint_every: 3
  metrics_every: 1
eval:
  trials: 3
  task: DynArmEnv2
  rate: 1.0
  at_end: false
