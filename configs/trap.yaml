# Trap reach (numpy, ~1 s to synthesize): a point mass steered to a noisily seen goal, with a relative-goal
# shortcut whose training-room distortion proprio can undo. Cyclic coord_descent is trapped (it ends at the
# shortcut alone, 001); gauss_southwell finds the oracle 110. See docs/tasks/trap.md for the landscape.
#   python -m mil_tune.run --config configs/trap.yaml                 # gauss_southwell (the default): 110
#   python -m mil_tune.run --config configs/trap.yaml --rule cyclic   # trapped at 001
name: trap
seed: 0

task:
  name: trap
  options: {n_train: 100, n_val: 30, n_test: 30, horizon: 30, gain: 0.15, max_step: 0.5, action_noise: 0.03,
            goal_noise: 0.1, bias_amp: 0.4, bias_freq: 0.5, val_offset: 0.3, test_offset: 0.8,
            scene_shift: 0.0, success_radius: 0.2}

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
  methods: [BC-NoMask, OracleMask, MIL-paper, MIL]
  searchers: [coord_descent, random]
