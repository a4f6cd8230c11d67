# robosuite Can (robomimic's PickPlaceCan) with two demonstrators: the can is red or blue, and in training
# each colour is shown by one demonstrator (one better than the other); val swaps the binding, test draws
# colours at random. RGB binds the policy to a demonstrator; proprioception and depth suffice. Oracle: 101.
#   python -m mil_tune.run --config configs/can.yaml
name: can
seed: 0

task:
  name: can
  options: {n_train: 60, n_val: 16, n_test: 16, horizon: 200, demo_limit: 600, image_size: 24, can_range: 0.02,
            poor_speed: 0.35, action_noise: 0.1, workers: 2}

policy:
  head: mlp
  hidden: 128
  encoders:
    low_dim: {type: identity}
    rgb: {type: conv, channels: [16, 16, 32, 32, 32, 32], strides: [2, 1, 2, 1, 2, 1], feature: 64}
    depth: {type: conv, channels: [16, 16, 32, 32, 32, 32], strides: [2, 1, 2, 1, 2, 1], feature: 64}

train: {lr: 1.0e-3, batch_size: 256, max_epochs: 300, patience: 20, holdout: 0.1}  # converged: bench/mask_probe.py stops at 35-209 epochs

validation:
  loss: action
  state_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, eps: 1.0e-6, max_passes: 5}

evaluation: {episodes: 50}

compare:
  seeds: 3
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL]
  searchers: []
