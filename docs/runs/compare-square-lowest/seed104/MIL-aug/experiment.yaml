# The resolved experiment of this run: every setting, defaults included.
# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).
name: square
seed: 104
task:
  name: square
  options:
    n_train: 100
    n_val: 20
    n_test: 20
    horizon: 400
    yaw_range: 0.25
    speeds:
    - 1.0
    - 0.7
    - 0.55
    tilts:
    - - 0.0
      - 0.0
      - 0.0
    - - 0.0
      - 0.25
      - 0.0
    - - 0.2
      - 0.0
      - 0.0
    joint_noise: 0.02
    action_noise: 0.1
    val_augment: 3
    aug_alphas:
    - 0.005
    - 0.01
    - 0.05
    aug_scale: 1.0
    sim_timestep: 0.005
    peg_half_width: 0.01
    workers: 2
data: null
modalities: null
kinds: {}
oracle_mask:
  object: 1
  eef_pos: 1
  eef_quat: 0
  eef_vel_ang: 0
  eef_vel_lin: 0
  gripper: 1
policy:
  head: mlp
  hidden: 256
  seq_len: 10
  encoders:
    low_dim:
      type: identity
    rgb:
      type: conv
      channels:
      - 16
      - 16
      - 32
      - 32
      - 64
      - 64
      strides:
      - 2
      - 1
      - 2
      - 1
      - 2
      - 1
      feature: 64
    depth:
      type: conv
      channels:
      - 16
      - 16
      - 32
      - 32
      - 64
      - 64
      strides:
      - 2
      - 1
      - 2
      - 1
      - 2
      - 1
      feature: 64
train:
  lr: 0.001
  batch_size: 256
  max_epochs: 800
  patience: 40
  holdout: 0.1
  min_epochs: 1
  frame_stride: 1
  weight_decay: 0.0
  mask_dropout: 0.0
validation:
  loss: dynamics_aug
  state_keys:
  - nut_pos
  - nut_quat
  - robot0_eef_pos
  - robot0_eef_quat
  - robot0_eef_vel_ang
  - robot0_eef_vel_lin
  - robot0_gripper_qpos
  - robot0_gripper_qvel
  t1: 0.2
  t2: 1.0
  aug_distance: state
  rollout_window: 30
  score_keys:
  - nut_pos
  - nut_quat
  - robot0_eef_pos
  - robot0_eef_quat
  - robot0_gripper_qpos
  episodes: 20
search:
  searcher: coord_descent
  rule: gauss_southwell
  reuse: true
  decision: sequential
  min_repeats: 2
  max_repeats: 4
  confidence: 0.8
  tie: lowest
  repeats: 1
  eps: 1.0e-06
  max_passes: 5
  num_samples: null
  mask: null
  order: null
resources:
  cpus_per_trial: 1.0
  gpus_per_trial: null
  max_concurrent: null
  address: null
  storage: null
tracking:
  uri: sqlite:///runs/report/compare-square-lowest/mlflow.db
  experiment: mil_tune-compare-square
  system_metrics: false
  wait_for_server_s: 30.0
evaluation:
  episodes: 50
compare:
  methods:
  - BC-NoMask
  - MaskDropout
  - MaskAverage
  - OracleMask
  - ContinuousMask
  - MIL-paper
  - MIL
  - MIL-aug
  searchers: []
  seeds: 5
  first_seed: 100
  mask_average: null
store:
  enabled: true
  path: null
