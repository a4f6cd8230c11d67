# The resolved experiment of this run: every setting, defaults included.
# python -m mil_tune.run --config <this file> reproduces it (same seed -> same mask).
name: can
seed: 101
task:
  name: can
  options:
    n_train: 60
    n_val: 16
    n_test: 16
    horizon: 200
    demo_limit: 600
    image_size: 24
    can_range: 0.02
    poor_speed: 0.35
    action_noise: 0.1
    sim_timestep: 0.005
    workers: 2
data: null
modalities: null
kinds: {}
oracle_mask:
  proprio: 1
  rgb: 0
  depth: 1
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
train:
  lr: 0.001
  batch_size: 256
  max_epochs: 300
  patience: 20
  holdout: 0.1
  min_epochs: 1
  frame_stride: 1
  weight_decay: 0.0
  mask_dropout: 0.0
validation:
  loss: action
  state_keys:
  - robot0_eef_pos
  - robot0_eef_quat
  - robot0_gripper_qpos
  t1: 0.2
  t2: 1.0
  aug_distance: state
  rollout_window: 0
  score_keys: []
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
  uri: sqlite:///runs/report/compare-can-lowest/mlflow.db
  experiment: mil_tune-compare-can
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
  searchers: []
  seeds: 3
  first_seed: 100
  mask_average: null
store:
  enabled: true
  path: null
