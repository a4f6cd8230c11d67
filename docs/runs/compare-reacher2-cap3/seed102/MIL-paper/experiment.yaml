# The resolved experiment of this run: every setting, defaults included.
# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).
name: reacher_setting2
seed: 102
task:
  name: reacher
  options:
    setting: 2
    n_train: 20
    n_val: 10
    n_test: 10
    horizon: 50
    image_size: 32
    kp: 0.3
    kd: 0.06
    action_noise: 0.1
    labels: clean
    target_split: auto
    arm_start: auto
    min_radius: 0.05
    max_radius: 0.2
    success_radius: 0.02
    redundant: none
    distance_noise: 0.02
    angle_noise: 0.0
    target_noise: 0.03
    tip_noise: 0.0
    image_cue: pad
    pad_radius: 0.05
    workers: 2
data: null
modalities: null
kinds: {}
oracle_mask:
  image: 0
  joint_vel: 1
  target_pos: 1
  fingertip_to_target: 1
policy:
  head: mlp
  hidden: 128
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
      - 32
      - 32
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
  batch_size: 64
  max_epochs: 300
  patience: 30
  holdout: 0.1
  min_epochs: 1
  frame_stride: 1
  weight_decay: 0.0
  mask_dropout: 0.0
validation:
  loss: action
  state_keys:
  - fingertip_to_target
  - joint_vel
  t1: 0.2
  t2: 1.0
  aug_distance: state
  rollout_window: 0
  score_keys: []
  episodes: 20
search:
  searcher: coord_descent
  rule: cyclic
  reuse: true
  decision: mean
  min_repeats: null
  max_repeats: null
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
  uri: sqlite:///runs/report/compare-reacher_setting2-cap3/mlflow.db
  experiment: mil_tune-compare-reacher_setting2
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
  - MIL-online
  searchers:
  - coord_descent
  - random
  - optuna
  seeds: 3
  first_seed: 100
  mask_average: null
store:
  enabled: true
  path: null
