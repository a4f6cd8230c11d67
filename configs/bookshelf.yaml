# Bookshelf reach (PyBullet Panda, two cameras): reach the shelf section named by the standing book's
# cover (seen only from the side); the lying book's cover (seen only from the top) is bound to it in
# training and val by two different pairings, and independent at test. Oracle: rgb_top=0.
#   python -m mil_tune.run --config configs/bookshelf.yaml      (what `make run` runs)
name: bookshelf
seed: 0

task:
  name: bookshelf
  options:
    n_train: 150            # the paper: 100-200 train / 10-50 val demos
    n_val: 30
    n_test: 30
    horizon: 30
    frame_skip: 2           # store every 2nd step: the expert is a state-feedback law, rows are self-contained
    image_size: 32          # the cues are solid colours; the label is ~4 px wide at 32 px
    label_size: 0.045
    max_step: 0.03
    gain: 0.35
    action_noise: 0.006
    start_noise: 0.03
    success_radius: 0.05
    workers: 2              # synthesis processes (same bytes whatever the count)

policy:
  head: mlp
  hidden: 128
  encoders:
    low_dim: {type: identity}
    # three stride-2 convolutions: 4.5x cheaper than six with stride-1 layers between, same masks and
    # test success on design seeds 0-2 (docs/tasks/bookshelf.md)
    rgb: {type: conv, channels: [8, 16, 32], strides: [2, 2, 2], feature: 64}

train:                      # images make epochs costly; the cue is learnt in a few hundred updates
  lr: 1.0e-3
  batch_size: 64            # 8 epochs of 64 (256 updates): 0.3x the time of 40 epochs of 256 (320 updates),
  max_epochs: 8             # same masks, test success and BC-NoMask on design seeds 0-2 (docs/tasks/bookshelf.md)
  patience: 3
  holdout: 0.1

validation:
  loss: action
  state_keys: [eef_pos, joint_pos]   # for `dynamics` / `dynamics_aug`

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, repeats: 1, eps: 1.0e-6, max_passes: 5}

resources: {cpus_per_trial: 1}      # gpus_per_trial: default 0.5 where the cluster has GPUs, else 0; max_concurrent: CPUs

evaluation: {episodes: 60}

compare:
  seeds: 5
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL, MIL-online]
  searchers: [coord_descent, random, optuna]
  # The paper's real Bookshelf has only the two views and averages "both, either one": here the camera
  # bits vary with proprioception on (a policy without it cannot steer).
  mask_average: ["rgb_top=1,rgb_side=1,proprio=1", "rgb_top=0,rgb_side=1,proprio=1", "rgb_top=1,rgb_side=0,proprio=1"]
