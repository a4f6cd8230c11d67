# MuJoCo Reacher, setting 1 (the paper's targeted distribution shift): a two-link arm reaches a target. The
# scene turns half a turn between environments: in train the arm starts at rest along +x and the targets lie
# in the top half of the reachable disc; in val/test it starts along -x and they lie in the bottom half.
# Five low-dimensional modalities; the target's distance is a noisy estimate (2 cm), its Cartesian position
# exact, so BC takes |target_pos| as a shortcut that does not extrapolate to the other half. Oracle: 11110.
#   python -m mil_tune.run --config configs/reacher_setting1.yaml
name: reacher_setting1
seed: 0

task:
  name: reacher
  options: {setting: 1, n_train: 50, n_val: 10, n_test: 10, horizon: 50, kp: 0.3, kd: 0.06, action_noise: 0.1,
            arm_start: rotated, target_split: halves, distance_noise: 0.02, angle_noise: 0.0, redundant: none,
            workers: 2}

policy:
  head: mlp                 # the paper's three-layer tanh MLP over identity encoders
  hidden: 128
  encoders:
    low_dim: {type: identity}

train: {lr: 1.0e-3, batch_size: 256, max_epochs: 200, patience: 15, holdout: 0.1}

validation:
  loss: dynamics            # Eq. 4-6: rollouts through a forward model of the state keys
  state_keys: [link_angle, target_angle, joint_vel]   # the arm's state, for `dynamics`

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, eps: 1.0e-6, max_passes: 5}

evaluation: {episodes: 50}  # the test metric: mean episode reward (and success: fingertip within 2 cm)

compare:
  seeds: 5
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL, MIL-online]
  searchers: [coord_descent, random, optuna]
