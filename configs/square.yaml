# robosuite Square (robomimic's NutAssemblySquare): a Panda picks the square nut up by its handle and
# drops it over the peg. Six low-dimensional modalities; the train, val and test robots differ in arm speed
# and wrist tilt, which the orientation and velocity sensors encode. Oracle: 110001 (object, eef_pos,
# gripper). The default validation is MIL-aug: noisy replays of each val demo, labelled success/failure.
#   python -m mil_tune.run --config configs/square.yaml
name: square
seed: 0

task:
  name: square
  options: {n_train: 100, n_val: 20, n_test: 20, horizon: 400, yaw_range: 0.25, speeds: [1.0, 0.7, 0.55],
            tilts: [[0.0, 0.0, 0.0], [0.0, 0.25, 0.0], [0.2, 0.0, 0.0]], joint_noise: 0.02, action_noise: 0.1,
            val_augment: 3, aug_alphas: [0.005, 0.01, 0.05], aug_scale: 1.0, workers: 2}

policy:
  head: mlp                 # the expert is a state-feedback law: no hidden phase, so no history is needed
  hidden: 256
  encoders:
    low_dim: {type: identity}

train: {lr: 1.0e-3, batch_size: 256, max_epochs: 800, patience: 40, holdout: 0.1}   # 100 epochs cut BC short

validation:
  loss: dynamics_aug        # MIL-aug (S/F): exp(L_s/t1) - exp(L_f/t2), distances in the state's units (Eq. 6's)
  # every key is predicted: a key left out is read from the val demo at t, and a recorded velocity tells the
  # policy what the demo did next (the rollout loss then ranked masks that read velocities first)
  state_keys: [nut_pos, nut_quat, robot0_eef_pos, robot0_eef_quat, robot0_eef_vel_ang, robot0_eef_vel_lin,
               robot0_gripper_qpos, robot0_gripper_qvel]
  # scored on the configuration (poses, fingers), not the velocities: in m/s and rad/s they are other units,
  # and they were ~70 % of the squared distance, a match of the val demonstrators' speed (README, Square)
  score_keys: [nut_pos, nut_quat, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  t1: 0.2
  t2: 1.0
  rollout_window: 30        # the forward model replays a val demo's actions within 2 % of the state's variance
                            # for 50 steps, 178 % at 100 (bench/forward_replay.py): restart the rollouts every 30

search: {searcher: coord_descent, rule: gauss_southwell, reuse: true, eps: 1.0e-6, max_passes: 5}

evaluation: {episodes: 50}

compare:
  seeds: 3
  methods: [BC-NoMask, MaskDropout, MaskAverage, OracleMask, ContinuousMask, MIL-paper, MIL, MIL-aug]
  searchers: []
