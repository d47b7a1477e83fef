# python -m dynarm.train task=DynArmEnv2 algo=sac variant=improved seed=0 episodes=...
# Every key here can be overridden on the command line; unknown keys are refused.
defaults:
  - task: DynArmEnv2          # tasks/<name>.yaml: every task parameter (task.reward.delta=..., ...)
  - reading: paper            # dynarm/conf/reading/{paper,reachable,varied}.yaml: which reading of the task
  - algo: sac                 # dynarm/conf/algo/{sac,ddpg}.yaml: hyper-parameters
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

variant: improved             # improved | traditional | guidance_only | reward_only
seed: 0
episodes: ${task.train_episodes}   # training episodes; the paper's 5,000 (Env1) / 10,000 (Env2)
num_envs: 1                   # >1 needs sim_backend=physx_cuda
sim_backend: physx_cpu        # physx_cpu | physx_cuda
device: auto                  # where networks live: auto (cuda with physx_cuda) | cpu | cuda
torch_threads: 1              # CPU threads for torch; 1 is fastest for one env's small tensors
out_dir: datasets             # runs go to <out_dir>/<task>[-<reading>]-<algo>-<variant>-s<seed>[-<hash of the other overrides>]
run_dir: null                 # or an explicit directory
resume: false                 # true: continue the interrupted run in run_dir exactly; auto: also start
                              # it if absent, skip it if finished (sweeps continued across sessions)
progress: true                # progress bar
compile: true                 # fuse the env's per-step math with torch.compile (eager if it cannot compile)
record: true                  # false: write no MCAP (only for measuring what recording costs; nothing to analyse)

train:
  buffer_size: 1000000
  learning_starts: 5000       # env steps of uniform random actions before the first update
  updates_per_step: 1.0       # gradient updates per env step (fractions accumulate)
  checkpoint_every: 100       # episodes between checkpoints; the train MCAP file rotates there too
  metrics_every: 10           # episodes between /train/metrics records

eval:
  trials: 500                 # the same 500 seeded scenarios for every policy
  task: DynArmEnv2            # evaluation scenarios come from this task's config, saved with the run as eval.task_config
  rate: 1.0                   # 1 = policy alone (as at the end of training); <1 keeps some IK term
  at_end: true                # evaluate when training finishes

hydra:
  run:
    dir: .                    # Hydra writes nothing for a single run (output_subdir: null) ...
  sweep:
    dir: ${out_dir}/sweeps/${now:%Y%m%d-%H%M%S}   # ... and a sweep's multirun.yaml goes here
    subdir: .
  output_subdir: null
  job:
    chdir: false
    config:
      override_dirname:       # run dirs: <task>[-<reading>]-<algo>-<variant>-s<seed>[-<hash of every other override>]
        kv_sep: "="
        item_sep: ","
        exclude_keys: [task, reading, algo, variant, seed, resume, progress, torch_threads, out_dir, run_dir]
