# Toy reach (numpy, ~1 s to synthesize): a point mass steered to a goal, with a goal marker that is a
# shortcut only in training and a distractor that shifts between environments. Oracle: 1100.
#   python -m mil_tune.run --config configs/toy.yaml
name: toy
seed: 0

task:
  name: toy
  options: {n_train: 100, n_val: 20, n_test: 20, horizon: 30, max_step: 0.3, gain: 0.3, action_noise: 0.03,
            success_radius: 0.1, val_augment: 0}

policy:
  head: mlp                 # the paper's three-layer tanh MLP
  hidden: 128
  encoders:
    low_dim: {type: identity}

train: {lr: 1.0e-3, batch_size: 256, max_epochs: 200, patience: 10, holdout: 0.1}

validation:
  loss: action              # Eq. 3; `dynamics` rolls out through a forward model of the state keys
  state_keys: [pos, vel]

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, repeats: 1, eps: 1.0e-6, max_passes: 5}

resources: {cpus_per_trial: 1}

evaluation: {episodes: 100}

compare:
  seeds: 5
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL, MIL-online]
  searchers: [coord_descent, random, optuna]
  # mask_average: unset -> five seeded draws of non-zero masks, as the paper does with many modalities
