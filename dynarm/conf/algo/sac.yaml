# SAC hyper-parameters (the paper gives none): Stable-Baselines3 defaults (CleanRL's, except
# its critic rate 1e-3 and its actor updates delayed to every second step).
# See dynarm/algos/sac.py for what each one does.
name: sac
hidden: [256, 256]
actor_lr: 3.0e-4
critic_lr: 3.0e-4
alpha_lr: 3.0e-4
gamma: 0.99
tau: 0.005
batch_size: 256
init_alpha: 1.0
autotune: true
target_entropy: null      # null -> -act_dim
policy_frequency: 1
critic_layer_norm: false  # true: Linear -> LayerNorm -> ReLU in each critic hidden layer (and target)
