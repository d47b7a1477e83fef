# Hydra's Ray launcher joining a running Ray cluster at $RAY_ADDRESS (e.g. head-node:6379):
#   RAY_ADDRESS=... python -m dynarm.train -m seed=0,1,2,3 hydra/launcher=ray_cluster
# With Ray's token authentication (on by default since Ray 2.61), RAY_AUTH_MODE=token and the
# cluster's RAY_AUTH_TOKEN must be set here as on its nodes.
defaults:
  - ray

ray:
  init:
    address: ${oc.env:RAY_ADDRESS}
    object_store_memory: null   # the plugin's default, which Ray refuses when joining a running cluster
  remote:
    num_cpus: 1                 # one training run per CPU (torch_threads=1)
