"""Shared helpers of the robosuite tasks (Square, Can): environment creation, the robot's observations,
the grip site's velocity, rendering settings and a process pool for synthesis.

robosuite and mujoco are imported inside the functions only, so that importing mil_tune.tasks needs
neither. Install (numpy 2 kept; robosuite's own pin of mink==0.0.5 would force numpy < 2)::

    pip install --no-deps robosuite==1.5.2      # what `make setup` does; its real dependencies are in
                                                # pyproject (mujoco, numba, termcolor, opencv-python-headless)

`mil_tune.tasks.simulators.ROBOSUITE` holds that command: a task built without robosuite names it in one line.

Headless rendering (Can's cameras) uses EGL (Debian: libegl1 libgl1); ``MUJOCO_GL`` defaults to ``egl``
here unless it is already set (``osmesa`` works too, with libosmesa6, and is slower).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

GRIP_SITE = "gripper0_right_grip_site"
FINGER_JOINTS = ("gripper0_right_finger_joint1", "gripper0_right_finger_joint2")
OSC_MAX_STEP = 0.05          # metres per step at action 1 in robosuite's default Panda OSC
SIM_TIMESTEP = 0.005         # physics step (s); robosuite's default is 0.002 (see make_env)


def _errors_only(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


def configure() -> None:
    """Process-wide settings, before robosuite is first imported: headless GL, image convention, quiet logs
    (robosuite warns at import about optional packages this project does not use)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    logger = logging.getLogger("robosuite_logs")
    if _errors_only not in logger.filters:
        logger.addFilter(_errors_only)
    import robosuite.macros as macros

    macros.IMAGE_CONVENTION = "opencv"      # images top row first (robosuite's default flips them)


def controller_config(speed: float) -> dict[str, Any]:
    """Panda OSC on position only (4-D action: dx, dy, dz, gripper), `speed` scaling its step per action."""
    from robosuite.controllers import load_composite_controller_config

    cfg = load_composite_controller_config(robot="Panda")
    arm = cfg["body_parts"]["right"]
    arm["type"] = "OSC_POSITION"
    arm["output_max"] = [OSC_MAX_STEP * speed] * 3
    arm["output_min"] = [-OSC_MAX_STEP * speed] * 3
    return cfg


def make_env(name: str, speed: float, cameras: tuple[str, ...] = (), timestep: float = SIM_TIMESTEP,
             **kwargs: Any) -> Any:  # robosuite ships no types
    """A robosuite environment with sparse reward (1 on success), no built-in horizon and a soft reset.

    With `cameras` it gets an offscreen renderer (the task renders them itself, see can.render).
    `timestep`: MuJoCo's physics step. At robosuite's 0.002 s a 20 Hz control step is 25 physics steps,
    each running the OSC in Python (~50 ms per control step under load); 0.005 s (10 physics steps) is ~3x
    faster and the scripted experts still succeed 10/10 in every environment (measured; 0.01 s: 9/10).
    robosuite reads the step from its macros when the environment is built: it is set for that and restored.
    """
    configure()
    import robosuite as suite
    import robosuite.macros as macros

    default, macros.SIMULATION_TIMESTEP = macros.SIMULATION_TIMESTEP, float(timestep)
    try:
        return suite.make(
            name, robots="Panda", controller_configs=controller_config(speed), has_renderer=False,
            has_offscreen_renderer=bool(cameras), use_camera_obs=False, reward_shaping=False, control_freq=20,
            horizon=100_000, ignore_done=True, hard_reset=False, initialization_noise=None, **kwargs)
    finally:
        macros.SIMULATION_TIMESTEP = default


def canonical_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """A unit quaternion (x, y, z, w) with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(q_xyzw, np.float64)
    return -q if q[3] < 0 else q


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    """Rotation matrix -> canonical quaternion (x, y, z, w)."""
    import robosuite.utils.transform_utils as T

    return canonical_quat(T.mat2quat(np.asarray(mat, np.float64).reshape(3, 3)))


def robot_obs(env: Any) -> dict[str, np.ndarray]:
    """End-effector (grip site) pose and velocities, gripper finger positions and velocities, world frame.

    The velocities are MuJoCo's site velocities (``get_site_xvelp``/``xvelr``): robosuite has no eef velocity
    observable. The orientation is the grip site's (robosuite's ``eef_quat_site``), w >= 0.
    """
    data = env.sim.data
    return {
        "robot0_eef_pos": np.array(data.get_site_xpos(GRIP_SITE), np.float32),
        "robot0_eef_quat": mat_to_quat(data.get_site_xmat(GRIP_SITE)).astype(np.float32),
        "robot0_eef_vel_ang": np.array(data.get_site_xvelr(GRIP_SITE), np.float32),
        "robot0_eef_vel_lin": np.array(data.get_site_xvelp(GRIP_SITE), np.float32),
        "robot0_gripper_qpos": np.array([data.get_joint_qpos(j) for j in FINGER_JOINTS], np.float32).reshape(2),
        "robot0_gripper_qvel": np.array([data.get_joint_qvel(j) for j in FINGER_JOINTS], np.float32).reshape(2),
    }


def gripper_width(obs: Mapping[str, np.ndarray]) -> float:
    q = obs["robot0_gripper_qpos"]
    return float(q[0] - q[1])


def reset_robot(env: Any, qpos: np.ndarray) -> None:
    """Reset `env` with the arm at joint angles `qpos` (robosuite reads the public ``init_qpos``)."""
    env.robots[0].init_qpos = np.asarray(qpos, np.float64)
    env.reset()


def home_qpos(env: Any) -> np.ndarray:
    """The Panda's default start pose (robosuite's robot model ``init_qpos``)."""
    return np.array(env.robots[0].robot_model.init_qpos, np.float64)


def set_free_body(env: Any, joint: str, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
    env.sim.data.set_joint_qpos(joint, np.concatenate([pos, quat_wxyz]))
    env.sim.data.set_joint_qvel(joint, np.zeros(6))
    env.sim.forward()


def yaw_quat_wxyz(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_to_mat(q_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

