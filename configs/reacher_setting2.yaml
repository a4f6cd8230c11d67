# MuJoCo Reacher, setting 2 (standard Reacher plus RGB): a top-down image, the joint velocities, the target
# position and the fingertip-to-target vector (both from a target tracker with 3 cm noise). In the train
# scene the target sits on a 5 cm yellow pad the camera sees; in val/test the pad lies elsewhere. The image
# is the over-specifying modality (BC takes the pad as the target). Oracle: 0111.
#   python -m mil_tune.run --config configs/reacher_setting2.yaml
name: reacher_setting2
seed: 0

task:
  name: reacher
  options: {setting: 2, n_train: 20, n_val: 10, n_test: 10, horizon: 50, image_size: 32, kp: 0.3, kd: 0.06,
            action_noise: 0.1, target_noise: 0.03, image_cue: pad, pad_radius: 0.05, workers: 2}

policy:
  head: mlp
  hidden: 128
  encoders:
    low_dim: {type: identity}
    rgb: {type: conv, channels: [16, 16, 32, 32, 32, 32], strides: [2, 1, 2, 1, 2, 1], feature: 64}  # the paper's six layers

train: {lr: 1.0e-3, batch_size: 64, max_epochs: 300, patience: 30, holdout: 0.1}

validation:
  loss: action
  state_keys: [fingertip_to_target, joint_vel]

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, eps: 1.0e-6, max_passes: 5}

evaluation: {episodes: 50}

compare:
  seeds: 5
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL, MIL-online]
  searchers: [coord_descent, random, optuna]
