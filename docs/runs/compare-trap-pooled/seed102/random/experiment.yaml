# The resolved experiment of this run: every setting, defaults included.
# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).
name: trap
seed: 102
task:
  name: trap
  options:
    n_train: 100
    n_val: 30
    n_test: 30
    horizon: 30
    max_step: 0.5
    gain: 0.15
    action_noise: 0.03
    goal_noise: 0.1
    bias_amp: 0.4
    bias_freq: 0.5
    val_offset: 0.3
    test_offset: 0.8
    scene_shift: 0.0
    success_radius: 0.2
data: null
modalities: null
kinds: {}
oracle_mask:
  proprio: 1
  goal: 1
  shortcut: 0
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
  max_epochs: 200
  patience: 10
  holdout: 0.1
  min_epochs: 1
  frame_stride: 1
  weight_decay: 0.0
  mask_dropout: 0.0
validation:
  loss: action
  state_keys:
  - pos
  - vel
  t1: 0.2
  t2: 1.0
  aug_distance: state
  rollout_window: 0
  score_keys: []
  episodes: 20
search:
  searcher: random
  rule: gauss_southwell
  reuse: true
  decision: pooled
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
  uri: sqlite:///runs/report/compare-trap-pooled/mlflow.db
  experiment: mil_tune-compare-trap
  system_metrics: false
  wait_for_server_s: 30.0
evaluation:
  episodes: 100
compare:
  methods:
  - BC-NoMask
  - OracleMask
  - MIL-paper
  - MIL
  searchers:
  - coord_descent
  - random
  seeds: 5
  first_seed: 100
  mask_average: null
store:
  enabled: true
  path: null
