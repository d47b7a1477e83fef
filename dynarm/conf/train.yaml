# python -m dynarm.train task=DynArmEnv2 algo=sac variant=improved seed=0 episodes=...
# Every key can be overridden on the command line; unknown keys are refused. What each run
# setting means, its default and its allowed values: dynarm/config.py (RunSettings, Training,
# Evaluation), checked when the config is resolved.
defaults:
  - dynarm_run                # dynarm/config.py RunSettings: variant, seed, train.*, eval.*, ...
  - task: DynArmEnv2          # tasks/<name>.yaml over the base task (TaskConfig): task.reward.delta=..., ...
  - reading: paper            # dynarm/conf/reading/{paper,reachable,varied}.yaml: which reading of the task
  - algo: sac                 # dynarm/conf/algo/{sac,ddpg}.yaml: hyper-parameters
  - _self_
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

episodes: ${task.train_episodes}   # training episodes; the paper's 5,000 (Env1) / 10,000 (Env2)
seeds: null                 # [0,1,2]: these seeds' runs side by side in one process, each as seed=k alone (dynarm/train.py)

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
        exclude_keys: [task, reading, algo, variant, seed, seeds, resume, progress, torch_threads, out_dir, run_dir]
