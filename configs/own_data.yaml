# Your own demonstrations (robomimic HDF5 or a LeRobot dataset): a template. Copy it next to your data and edit.
#   python -m mil_tune.run --config path/to/own_data.yaml
#   python -m mil_tune.compare --config path/to/own_data.yaml --seeds 3
#
# robomimic's layout: data/<demo>/obs/<key> (T, ...), data/<demo>/actions (T, A), optionally
# data/<demo>/next_obs/<key>; rewards, dones, states, num_samples and data/@env_args load too. Images uint8
# HxWx3 (rgb) or HxW[x1] (depth); low-dim as float. docs/own_data.md has the formats and their errors.
# D_val should come from a *shifted* environment (another lab, operator or object set): the validation
# loss can only expose a spurious modality where its shortcut breaks.
name: my_robot

data:                       # paths relative to this file; a split is one of three forms:
  train: demos/train.hdf5   #   a whole HDF5 file
  val: demos/val.hdf5
  test: demos/test.hdf5     # optional: reported as the offline action loss of the chosen policy
  # One robomimic file, its splits named by filter keys (mask/<key>: arrays of demo names). On robomimic's
  # multi-human datasets the keys name operators by quality: train on some, validate on others, and D_val
  # is shifted for free (a modality that only recognises an operator's habits stops helping there);
  # train/valid split every operator's demos at random (held out, not shifted):
  #   train: {file: demos/multi_operator.hdf5, filter_key: better}
  #   val: {file: demos/multi_operator.hdf5, filter_key: worse}
  #   test: {file: demos/multi_operator.hdf5, filter_key: okay}
  # A LeRobot (v3.0) dataset's episodes, a list or "start:stop" (either end open):
  #   train: {lerobot: datasets/my_robot, episodes: "0:40"}
  #   val: {lerobot: datasets/my_robot_other_table}
  # A val split sharing a demo with train, or a test split sharing one with either, is refused.

modalities:                 # one mask bit per modality; a modality groups obs keys
  # (LeRobot: features, e.g. [observation.images.wrist], or named components, ["observation.state[x,y,z]"])
  proprio: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  object: [object]
  rgb_agentview: [agentview_image]
  rgb_wrist: [robot0_eye_in_hand_image]

kinds: {}                   # optional, e.g. {agentview_image: rgb}; otherwise inferred from shape and dtype
oracle_mask: null           # optional, only for reporting, e.g. "proprio=1,object=1,rgb_agentview=0,rgb_wrist=1"

policy:
  head: lstm                # robomimic's choice for its tasks; mlp for memoryless experts
  hidden: 256
  seq_len: 10               # LSTM windows, in training and at every use (the state resets every seq_len steps)
  encoders:
    low_dim: {type: identity}
    rgb: {type: conv, channels: [16, 16, 32, 32, 64, 64], strides: [2, 1, 2, 1, 2, 1], feature: 64}
    depth: {type: conv, channels: [16, 32, 32], strides: [2, 2, 1], feature: 32}

train: {lr: 1.0e-3, batch_size: 256, max_epochs: 200, patience: 10, holdout: 0.1}

validation:
  loss: dynamics            # action (Eq. 3) | dynamics (Eq. 4-6) | dynamics_aug (MIL-aug: val demos need attr success=0|1)
  state_keys: [robot0_eef_pos, robot0_gripper_qpos]
  t1: 0.2                   # MIL-aug temperatures
  t2: 1.0

search:
  searcher: coord_descent   # coord_descent | random | optuna | exhaustive | fixed (with mask: ...)
  rule: gauss_southwell     # gauss_southwell (the default, bench/rules.py) | cyclic | random
  reuse: true
  decision: pooled          # pooled (paired tests, noise pooled over steps) | sequential (each step alone) | mean (with repeats: N; N 1 is the paper's draw)
  min_repeats: null         # seeds every candidate of a later step starts with: null is 1 (pooled), 2 (sequential)
  max_repeats: null         # the cap, not separated by then a tie: null is 3 (pooled), 4 (sequential)
  confidence: 0.8           # of the paired t-interval that separates two masks
  tie: lowest               # what a tie keeps: lowest (mean loss) | fewer (modalities) | current
  eps: 1.0e-6
  max_passes: 5

resources:
  cpus_per_trial: 1
  gpus_per_trial: null      # default: 0.5 where the cluster has GPUs (a pair of masks shares one), else 0
  max_concurrent: null      # default: the CPUs Ray sees
  address: null             # a Ray cluster (ray://host:10001 or host:6379); default: local Ray

tracking:
  uri: null                 # default: sqlite:///<run dir>/mlflow.db; or http://your-mlflow:5000
  experiment: null          # default: mil_tune-<name>

compare:                    # offline: MIL-online and closed-loop success need an environment
  seeds: 3
  methods: [BC-NoMask, MaskDropout, MaskAverage, ContinuousMask, MIL]
  searchers: [coord_descent, random]
