# DDPG hyper-parameters (the paper gives none): CleanRL defaults, except policy_frequency
# (CleanRL: 2, TD3's delayed update; 1 here, as in the original DDPG) and twin_critics
# (on: with one critic, its Q diverged on this task).
# See dynarm/algos/ddpg.py for what each one does.
name: ddpg
hidden: [256, 256]
actor_lr: 3.0e-4
critic_lr: 3.0e-4
gamma: 0.99
tau: 0.005
batch_size: 256
exploration_noise: 0.1    # Gaussian, in action units (actions in [-1, 1])
policy_frequency: 1
critic_layer_norm: false  # true: Linear -> LayerNorm -> ReLU in each critic hidden layer (and target)
twin_critics: true        # two critics, the smaller target critic in the Bellman target (clipped double Q)
