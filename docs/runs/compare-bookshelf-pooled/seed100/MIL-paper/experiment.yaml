# The resolved experiment of this run: every setting, defaults included.
# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).
name: bookshelf
seed: 100
task:
  name: bookshelf
  options:
    n_train: 150
    n_val: 30
    n_test: 30
    horizon: 30
    frame_skip: 2
    image_size: 32
    label_size: 0.045
    max_step: 0.03
    gain: 0.35
    action_noise: 0.006
    start_noise: 0.03
    success_radius: 0.05
    workers: 2
data: null
modalities: null
kinds: {}
oracle_mask:
  rgb_top: 0
  rgb_side: 1
  proprio: 1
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
      - 8
      - 16
      - 32
      strides:
      - 2
      - 2
      - 2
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
  max_epochs: 8
  patience: 3
  holdout: 0.1
  min_epochs: 1
  frame_stride: 1
  weight_decay: 0.0
  mask_dropout: 0.0
validation:
  loss: action
  state_keys:
  - eef_pos
  - joint_pos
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
  uri: sqlite:///runs/report/compare-bookshelf-pooled/mlflow.db
  experiment: mil_tune-compare-bookshelf
  system_metrics: false
  wait_for_server_s: 30.0
evaluation:
  episodes: 60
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
  seeds: 5
  first_seed: 100
  mask_average:
  - rgb_top=1,rgb_side=1,proprio=1
  - rgb_top=0,rgb_side=1,proprio=1
  - rgb_top=1,rgb_side=0,proprio=1
store:
  enabled: true
  path: null
