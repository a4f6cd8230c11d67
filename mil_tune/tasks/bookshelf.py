"""Bookshelf reach (the paper's real-robot task, simulated): a Franka Panda reaches one of three shelf
sections, chosen by the cover of a standing book; a book lying next to it carries a spurious cover.

Scene. A PyBullet Panda on a table faces a bookshelf with three sections (left, center, right). To its left
stand two books: a *standing* book whose off-white cover has a small coloured label (red / green / blue ->
left / center / right, in every environment: the true cue) and, behind it from the side camera, a book
*lying* flat whose top is one solid colour (yellow / cyan / magenta: the simpler, spurious cue).

Modalities:
- ``rgb_top``  (``top_image``) a top-down camera over the books: sees the lying cover only. Spurious.
- ``rgb_side`` (``side_image``) a horizontal camera facing the standing cover, which hides the lying book
  completely. Needed: the only view of the goal.
- ``proprio``  (``joint_pos`` 7 joint angles, ``eef_pos`` end-effector position): needed to steer.
The oracle mask is ``rgb_top=0, rgb_side=1, proprio=1``.

Environments (one HDF5 file each; ``pairing`` and ``binding`` recorded as file attributes): in ``train``
the lying cover is bound to the standing one by a fixed pairing, in ``val`` by another pairing, in ``test``
the two are drawn independently.

Expert and dynamics. Actions are end-effector position deltas (3-D, at most ``max_step`` m). A step is
kinematic: inverse kinematics to ``eef + action``, then ``resetJointState``. The expert is the feedback law
``clip(gain * (target - eef), max_step)`` towards the section's target point, a function of the state alone,
so BC can reproduce it closed-loop; demos execute it plus a little noise and record the clean action.
Success: the end effector ends within ``success_radius`` of the correct section's target point.
Synthesis runs one DIRECT client per worker process; same seed, same bytes whatever the worker count.
Sizes, speed and what BC reaches on them: docs/tasks/bookshelf.md.

Preview: ``python -m mil_tune.tasks.bookshelf --preview DIR [--seed N]`` writes PNGs of both views.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mil_tune.data import DataConfig, Demo, Modality
from mil_tune.fields import NonNegFloat, PosFloat, PosInt, spec
from mil_tune.tasks.base import Controller, DemoJob, Episode, Task
from mil_tune.tasks.simulators import PYBULLET

SECTIONS = ("left", "center", "right")
SECTION_Y = (0.3, 0.0, -0.3)                  # left is +y seen from the robot (which faces +x)
SECTION_TARGET_X, SECTION_TARGET_Z = 0.56, 0.45
START_EEF = np.array([0.35, 0.0, 0.55])
CAMERAS = {"top_image": "top", "side_image": "side"}  # obs key -> camera

# Standing cover labels (true cue) and lying covers (spurious cue), one per section id.
LABEL_COLOURS = ((0.9, 0.1, 0.1), (0.1, 0.65, 0.1), (0.1, 0.2, 0.9))
LYING_COLOURS = ((1.0, 0.85, 0.0), (0.0, 0.8, 0.85), (0.85, 0.1, 0.75))
COVER_BG = (0.88, 0.88, 0.82)
PAGES = (0.97, 0.97, 0.95)

# pairing[s] = the lying cover shown with standing cover s; -1: drawn independently.
PAIRINGS = {"train": (1, 2, 0), "val": (2, 0, 1), "test": (-1, -1, -1)}

HOME_Q = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785)
ARM_JOINTS = tuple(range(7))
EEF_LINK = 11                                 # panda_grasptarget
DOWN = (1.0, 0.0, 0.0, 0.0)                   # quaternion (x, y, z, w): gripper pointing down

# Books (all metres): standing book centred at BOOK_X, STAND_Y, its cover facing +y (the side camera).
BOOK_X, STAND_Y, LYING_Y = 0.30, 0.55, 0.40
STAND_HALF = (0.08, 0.015, 0.11)
LYING_HALF = (0.07, 0.09, 0.015)


@spec
class BookshelfOptions:
    n_train: PosInt = 150
    n_val: PosInt = 30
    n_test: PosInt = 30
    horizon: PosInt = 30
    frame_skip: PosInt = 2             # store every k-th step of a demo
    image_size: PosInt = 32
    label_size: PosFloat = 0.045       # side of the coloured label on the standing cover (m)
    max_step: PosFloat = 0.03
    gain: PosFloat = 0.35
    action_noise: NonNegFloat = 0.006
    start_noise: NonNegFloat = 0.03
    success_radius: PosFloat = 0.05
    workers: PosInt = 2


# --- the scene ---------------------------------------------------------------------------------------
def _panda_urdf(tmpdir: str) -> str:
    """The stock Panda URDF with its visual meshes swapped for the (much lighter) collision meshes."""
    import pybullet_data

    src = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (src / "panda.urdf").read_text()
    text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = re.sub(r"package://meshes/", (src / "meshes").as_posix() + "/", text)
    out = Path(tmpdir) / "panda_collision_visuals.urdf"
    out.write_text(text)
    return str(out)


class Scene:
    """One pybullet DIRECT client holding the robot, shelf and books; kinematic stepping and rendering."""

    def __init__(self, image_size: int, label_size: float) -> None:
        import pybullet as p

        self.p = p
        self.size = image_size
        self.label_size = label_size
        self.cid = p.connect(p.DIRECT)
        tmp = tempfile.mkdtemp(prefix="mil_bookshelf_")
        try:
            self.robot = p.loadURDF(_panda_urdf(tmp), useFixedBase=True, physicsClientId=self.cid)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        for j in (9, 10):
            p.resetJointState(self.robot, j, 0.02, physicsClientId=self.cid)
        info = [p.getJointInfo(self.robot, j, physicsClientId=self.cid) for j in ARM_JOINTS]
        self.lower = [i[8] for i in info]
        self.upper = [i[9] for i in info]
        self.ranges = [u - lo for u, lo in zip(self.upper, self.lower, strict=True)]
        self._build(label_size)
        self._cameras()

    def _box(self, half: tuple[float, float, float], pos: tuple[float, float, float],
             rgb: tuple[float, float, float]) -> int:
        p = self.p
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(*rgb, 1.0),
                                  physicsClientId=self.cid)
        return p.createMultiBody(0, -1, vis, basePosition=pos, physicsClientId=self.cid)

    def _build(self, label_size: float) -> None:
        wood, table = (0.55, 0.38, 0.22), (0.62, 0.6, 0.56)
        self._box((0.55, 0.9, 0.02), (0.35, 0.0, -0.02), table)
        # Bookshelf: back, two sides, two dividers, bottom and top boards; sections centred at SECTION_Y.
        sx = 0.78
        self._box((0.01, 0.46, 0.2), (sx + 0.12, 0.0, 0.5), wood)
        for y in (-0.45, -0.15, 0.15, 0.45):
            self._box((0.12, 0.01, 0.2), (sx, y, 0.5), wood)
        for z in (0.3, 0.7):
            self._box((0.12, 0.46, 0.01), (sx, 0.0, z), wood)
        self._box((0.12, 0.46, 0.15), (sx, 0.0, 0.15), (0.45, 0.3, 0.18))
        # Standing book: pages, cover plate inset 2 cm from the top (so the top camera never sees its
        # edge), and a small label on the cover.
        hx, hy, hz = STAND_HALF
        self._box(STAND_HALF, (BOOK_X, STAND_Y, hz), PAGES)
        cover_y = STAND_Y + hy + 0.001
        self.stand_cover = self._box((hx - 0.01, 0.001, hz - 0.02), (BOOK_X, cover_y, hz - 0.01), COVER_BG)
        ls = label_size / 2
        self.label = self._box((ls, 0.001, ls), (BOOK_X, cover_y + 0.002, hz + 0.01), LABEL_COLOURS[0])
        # Lying book behind the standing one (from the side camera): pages and a cover on top.
        lx, ly, lz = LYING_HALF
        self._box(LYING_HALF, (BOOK_X, LYING_Y, lz), PAGES)
        self.lying_cover = self._box((lx - 0.005, ly - 0.005, 0.001), (BOOK_X, LYING_Y, 2 * lz + 0.001),
                                     LYING_COLOURS[0])

    def _cameras(self) -> None:
        p = self.p
        # camera -> (view, projection) matrices
        self.cameras = {
            # Top: straight down over the lying book; the standing cover faces +y, away from it.
            "top": (p.computeViewMatrix((BOOK_X, LYING_Y, 0.95), (BOOK_X, LYING_Y, 0.0), (1.0, 0.0, 0.0)),
                    p.computeProjectionMatrixFOV(22.0, 1.0, 0.3, 1.2)),
            # Side: horizontal, facing the standing cover from +y, at a height where the standing book hides
            # the lying one.
            "side": (p.computeViewMatrix((BOOK_X, STAND_Y + 0.75, 0.12), (BOOK_X, STAND_Y, 0.11), (0.0, 0.0, 1.0)),
                     p.computeProjectionMatrixFOV(22.0, 1.0, 0.2, 3.0)),
        }

    def set_covers(self, standing: int, lying: int) -> None:
        p = self.p
        p.changeVisualShape(self.label, -1, rgbaColor=(*LABEL_COLOURS[standing], 1.0),
                            physicsClientId=self.cid)
        p.changeVisualShape(self.lying_cover, -1, rgbaColor=(*LYING_COLOURS[lying], 1.0),
                            physicsClientId=self.cid)

    def set_colour(self, body: int, rgb: tuple[float, float, float]) -> None:
        self.p.changeVisualShape(body, -1, rgbaColor=(*rgb, 1.0), physicsClientId=self.cid)

    def _render(self, view: Any, proj: Any, size: int) -> np.ndarray:
        p = self.p
        _, _, rgba, _, _ = p.getCameraImage(size, size, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
                                            lightDirection=(0.3, 0.6, 1.0), physicsClientId=self.cid)
        return np.asarray(rgba, np.uint8).reshape(size, size, 4)[:, :, :3].copy()

    def render(self, size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Both cameras' images: (top, side)."""
        return self.render_view("top", size), self.render_view("side", size)

    def render_view(self, camera: str, size: int | None = None) -> np.ndarray:
        """One camera's image: `camera` "top" or "side"."""
        view, proj = self.cameras[camera]
        return self._render(view, proj, size or self.size)

    def overview(self, size: int) -> np.ndarray:
        """A wide shot of the whole scene (for the preview only)."""
        view = self.p.computeViewMatrix((-0.6, 0.9, 1.1), (0.45, 0.0, 0.3), (0.0, 0.0, 1.0))
        return self._render(view, self.p.computeProjectionMatrixFOV(50.0, 1.0, 0.1, 5.0), size)

    # --- kinematics --------------------------------------------------------------------------------------
    def joints(self) -> np.ndarray:
        states = self.p.getJointStates(self.robot, ARM_JOINTS, physicsClientId=self.cid)
        return np.array([s[0] for s in states])

    def eef(self) -> np.ndarray:
        return np.array(self.p.getLinkState(self.robot, EEF_LINK, computeForwardKinematics=True,
                                            physicsClientId=self.cid)[4])

    def _set(self, q: np.ndarray) -> None:
        for j, v in zip(ARM_JOINTS, q, strict=True):
            self.p.resetJointState(self.robot, j, float(v), physicsClientId=self.cid)

    def move_to(self, target: np.ndarray, iterations: int = 1) -> None:
        """Kinematic step: IK (gripper down, null space pulled to the home pose), then resetJointState."""
        for _ in range(iterations):
            q = self.p.calculateInverseKinematics(
                self.robot, EEF_LINK, [float(x) for x in target], DOWN, lowerLimits=self.lower,
                upperLimits=self.upper, jointRanges=self.ranges, restPoses=list(HOME_Q), maxNumIterations=100,
                residualThreshold=1e-6, physicsClientId=self.cid)
            self._set(np.asarray(q[:7]))

    def reset_arm(self, start: np.ndarray) -> None:
        """Home pose, then settle onto the start point before the episode begins."""
        self._set(np.asarray(HOME_Q))
        self.move_to(start, iterations=20)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.p.disconnect(physicsClientId=self.cid)


def section_target(section: int) -> np.ndarray:
    return np.array([SECTION_TARGET_X, SECTION_Y[section], SECTION_TARGET_Z])


def draw_covers(rng: np.random.Generator, env: str) -> tuple[int, int]:
    """(standing, lying) cover ids for one episode of `env`; the goal section is the standing id."""
    standing = int(rng.integers(3))
    pair = PAIRINGS[env][standing]
    lying = int(rng.integers(3)) if pair < 0 else int(pair)
    return standing, lying


# --- episodes (run in worker processes) ----------------------------------------------------------------
_SCENE: Scene | None = None
_SCENE_PID = -1


def _scene(o: BookshelfOptions) -> Scene:
    """This process's scene (one DIRECT client per process; a forked child builds its own)."""
    global _SCENE, _SCENE_PID
    if os.getpid() != _SCENE_PID:
        _SCENE, _SCENE_PID = None, os.getpid()
    if _SCENE is None or (_SCENE.size, _SCENE.label_size) != (o.image_size, o.label_size):
        if _SCENE is not None:
            _SCENE.close()
        _SCENE = Scene(o.image_size, o.label_size)
    return _SCENE


def _state(scene: Scene) -> dict[str, np.ndarray]:
    return {"joint_pos": scene.joints().astype(np.float32), "eef_pos": scene.eef().astype(np.float32)}


def _obs(scene: Scene, reads: frozenset[str] | None = None) -> dict[str, np.ndarray]:
    """The observation; with `reads`, only the cameras it names are rendered (a render is most of a step)."""
    images = {key: scene.render_view(camera) for key, camera in CAMERAS.items() if reads is None or key in reads}
    return {**images, **_state(scene)}


def _clip(a: np.ndarray, max_step: float) -> np.ndarray:
    n = float(np.linalg.norm(a))
    return a if n <= max_step else a * (max_step / n)


def expert_action(eef: np.ndarray, section: int, o: BookshelfOptions) -> np.ndarray:
    return _clip(o.gain * (section_target(section) - eef), o.max_step)


def _draw_start(rng: np.random.Generator, env: str, o: BookshelfOptions) -> tuple[int, int, np.ndarray]:
    """An episode's (standing, lying) covers and the arm's start, drawn from `rng` alone."""
    standing, lying = draw_covers(rng, env)
    return standing, lying, START_EEF + rng.uniform(-o.start_noise, o.start_noise, 3)


def _episode_start(scene: Scene, rng: np.random.Generator, env: str, o: BookshelfOptions) -> tuple[int, int]:
    standing, lying, start = _draw_start(rng, env, o)
    scene.set_covers(standing, lying)
    scene.reset_arm(start)
    return standing, lying


class BookshelfReach(Task):
    """Reach the shelf section named by the standing book's cover; the lying book's cover is a shortcut."""

    name = "bookshelf"
    simulators = (PYBULLET,)
    Options = BookshelfOptions
    options: BookshelfOptions
    state_keys = ("eef_pos", "joint_pos")
    pool_chunksize = 4  # a demo takes a fraction of a second: hand them out a few at a time
    episodes_apart = True
    episode_groups = ("per_section", SECTIONS)

    def data_config(self, root: Path) -> DataConfig:
        return DataConfig(
            splits=self.split_paths(root),
            modalities=(Modality("rgb_top", ("top_image",)), Modality("rgb_side", ("side_image",)),
                        Modality("proprio", ("joint_pos", "eef_pos"))),
            oracle_mask={"rgb_top": 0, "rgb_side": 1, "proprio": 1},
        )

    # --- the template's hooks ------------------------------------------------------------------------------
    def make_demo(self, job: DemoJob) -> Demo:
        """The expert from a random start to the standing cover's section, every `frame_skip`-th step kept.

        Only the kept steps are rendered (rendering is most of a demo's time); the action noise is still
        drawn at every step."""
        o = self.options
        scene = _scene(o)
        rng = job.rng()
        standing, lying = _episode_start(scene, rng, job.split, o)
        rows, nexts, actions, rewards = [], [], [], []
        for t in range(o.horizon):
            kept = t % o.frame_skip == 0
            if kept:
                rows.append(_obs(scene))
            a = expert_action(scene.eef(), standing, o)
            executed = _clip(a + o.action_noise * rng.standard_normal(3), o.max_step)
            scene.move_to(scene.eef() + executed)
            if kept:
                nexts.append(_state(scene))
                actions.append(a)
                rewards.append(-float(np.linalg.norm(section_target(standing) - scene.eef())))
        return Demo.episode(rows, actions, nexts, rewards, standing=standing, lying=lying, section=SECTIONS[standing])

    def split_attrs(self, split: str) -> dict[str, Any]:
        return {"pairing": np.array(PAIRINGS[split]), "binding": PAIRINGS[split][0] >= 0,
                "sections": ",".join(SECTIONS), "label_colours": np.array(LABEL_COLOURS),
                "lying_colours": np.array(LYING_COLOURS)}

    def run_episodes(self, controller: Controller, seed: int, env: str, indices: range) -> list[Episode]:
        o = self.options
        rng = self.split_rng(seed, env, 7, 7)
        # Every earlier episode's start is drawn too (numbers only), so episode i starts alike in any chunk.
        starts = [_draw_start(rng, env, o) for _ in range(indices.stop)]
        return [self._episode(controller, *starts[i]) for i in indices]

    def _episode(self, controller: Controller, standing: int, lying: int, start: np.ndarray) -> Episode:
        o = self.options
        scene = _scene(o)
        scene.set_covers(standing, lying)
        scene.reset_arm(start)
        controller.reset()
        ret = 0.0
        target = section_target(standing)
        for _ in range(o.horizon):
            a = np.asarray(controller.act(_obs(scene, controller.reads)), np.float64).reshape(3)
            if not np.isfinite(a).all():
                a = np.zeros(3)
            scene.move_to(scene.eef() + _clip(a, o.max_step))
            ret -= float(np.linalg.norm(target - scene.eef()))
        d = float(np.linalg.norm(target - scene.eef()))
        return Episode(d < o.success_radius, ret, SECTIONS[standing], {"final_distance": d})

    def expert_controller(self) -> ExpertController:
        return ExpertController(self.options)


class ExpertController:
    """The scripted expert as a closed-loop controller: it reads the goal off the side camera's label."""

    reads = frozenset({"side_image", "eef_pos"})

    def __init__(self, options: BookshelfOptions) -> None:
        self.o = options
        self.section: int | None = None

    def reset(self) -> None:
        self.section = None

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.section is None:
            self.section = read_label(obs["side_image"])
        return expert_action(np.asarray(obs["eef_pos"], np.float64), self.section, self.o)


def read_label(side_image: np.ndarray) -> int:
    """Which label colour the side image shows most pixels of."""
    img = side_image.reshape(-1, 3).astype(np.float32) / 255.0
    counts = []
    for colour in LABEL_COLOURS:
        c = np.asarray(colour, np.float32)
        # Shading scales a colour; compare chromaticity.
        chroma = img / np.maximum(img.sum(1, keepdims=True), 1e-3)
        counts.append(int((np.abs(chroma - c / c.sum()).sum(1) < 0.12).sum()))
    return int(np.argmax(counts))


# --- preview -------------------------------------------------------------------------------------------
def preview(out: Path, seed: int = 0, episodes: int = 3, size: int = 160) -> list[Path]:
    """PNGs of both camera views (at `size` px and at the data's size) for a few episodes of each split."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task = BookshelfReach()
    o = task.options
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scene = _scene(o)
    written = []
    for env in ("train", "val", "test"):
        rng = task.split_rng(seed, env, 99)
        fig, axes = plt.subplots(episodes, 5, figsize=(12.5, 2.8 * episodes), squeeze=False)
        for e in range(episodes):
            standing, lying = _episode_start(scene, rng, env, o)
            images = (scene.overview(2 * size), *scene.render(size), *scene.render())
            titles = (f"{env}: goal {SECTIONS[standing]}", f"top (lying cover {lying})",
                      f"side (label {standing})", f"top {o.image_size}px", f"side {o.image_size}px")
            for ax, img, title in zip(axes[e], images, titles, strict=True):
                ax.imshow(img, interpolation="nearest")
                ax.set_title(title, fontsize=8)
                ax.axis("off")
        path = out / f"bookshelf_{env}_seed{seed}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=80)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m mil_tune.tasks.bookshelf",
                                 description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--preview", metavar="DIR", type=Path, required=True, help="write camera-view PNGs here")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for path in preview(args.preview, args.seed):
        print(path)


if __name__ == "__main__":
    main()
