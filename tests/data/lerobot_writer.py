"""A small LeRobot dataset written by LeRobot's own writer, for the reader's tests.

`reach_episode` makes the frames (numpy only, so a test can rebuild what was written); `write_reach`
hands them to lerobot-dataset's `LeRobotDataset.create` / `add_frame` / `save_episode` / `finalize`, in a
process of its own (`python -m tests.data.lerobot_writer ROOT`): the writer imports torchvision, and the
test process keeps none of its modules.

The task is the toy's in miniature: a point at (x, y) steps towards a goal (goal_x, goal_y); the state
holds both, the top camera (a video) and the side camera (PNG images) show the goal as a bright square.
Episodes from `SHIFT_FROM` on put the goal in another quarter of the arena.
"""

from __future__ import annotations

import importlib.machinery
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np

STATE_NAMES = ["x", "y", "goal_x", "goal_y"]
SIDE = 16  # image side, pixels
FPS = 10
SHIFT_FROM = 6


def reach_episode(episode: int, steps: int = 8, seed: int = 0) -> dict[str, np.ndarray]:
    """One episode's frames: state (T, 4), action (T, 2), the two cameras (T, 16, 16, 3) uint8."""
    rng = np.random.default_rng([seed, episode])
    low = 0.5 if episode >= SHIFT_FROM else 0.0
    goal = rng.uniform(low, low + 0.5, size=2)
    pos = rng.uniform(0.0, 1.0, size=2)
    states, actions, images = [], [], []
    for _ in range(steps):
        action = np.clip(goal - pos, -0.2, 0.2)
        states.append(np.concatenate([pos, goal]))
        actions.append(action)
        image = np.full((SIDE, SIDE, 3), 40, np.uint8)
        r, c = (goal * (SIDE - 4)).astype(int)
        image[r:r + 4, c:c + 4] = 230
        images.append(image)
        pos = pos + action
    return {"observation.state": np.asarray(states, np.float32), "action": np.asarray(actions, np.float32),
            "observation.images.top": np.stack(images), "observation.images.side": np.stack(images)[:, ::-1].copy()}


FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (4,), "names": STATE_NAMES},
    "observation.images.top": {"dtype": "video", "shape": (SIDE, SIDE, 3), "names": ["height", "width", "channels"]},
    "observation.images.side": {"dtype": "image", "shape": (SIDE, SIDE, 3), "names": ["height", "width", "channels"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["dx", "dy"]},
}  # no next.reward / next.done: lerobot-dataset 0.4.4 cannot write shape-(1,) features under numpy >= 2.3


def _writer() -> type:
    """lerobot-dataset's LeRobotDataset. The package imports torchvision at module level, for the
    transforms of its readers; this machine has no torchvision build for the pinned CPU torch (PyPI's is
    CUDA-linked and fails to import), and writing never calls it, so an empty module stands in for it
    when none imports. Only this writer process sees it."""
    try:
        import torchvision  # noqa: F401
    except (ImportError, RuntimeError, OSError):
        for name in ("torchvision", "torchvision.transforms"):
            stub = types.ModuleType(name)
            stub.__spec__ = importlib.machinery.ModuleSpec(name, None)
            sys.modules[name] = stub
        sys.modules["torchvision"].transforms = sys.modules["torchvision.transforms"]  # type: ignore[attr-defined]
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def _write(root: Path, episodes: int, steps: int, seed: int) -> None:
    dataset = _writer().create(repo_id="mil_tune/reach", fps=FPS, features=FEATURES, root=root, use_videos=True)
    for e in range(episodes):
        frames = reach_episode(e, steps, seed)
        for t in range(steps):
            dataset.add_frame({**{k: v[t] for k, v in frames.items()}, "task": "reach the goal"})
        dataset.save_episode()
    dataset.finalize()


def write_reach(root: Path, episodes: int = 9, steps: int = 8, seed: int = 0) -> Path:
    """Write the dataset under `root` (which must not exist) with LeRobot's writer, in a subprocess whose
    Hugging Face caches live beside it, offline."""
    cache = root.parent / f".{root.name}-hf"
    env = {**os.environ, "HF_HOME": str(cache), "HF_DATASETS_CACHE": str(cache / "datasets"),
           "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    out = subprocess.run([sys.executable, "-m", "tests.data.lerobot_writer", str(root), str(episodes), str(steps),
                          str(seed)], env=env, capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise RuntimeError(f"LeRobot's writer failed:\n{out.stderr[-3000:]}")
    return root



def as_v21(v30: Path, dest: Path) -> Path:
    """The same dataset in LeRobot's v2.1 layout, as lerobot's `convert_dataset_v21_to_v30` reads it: one data
    file and one video per episode (`data/chunk-000/episode_000000.parquet`,
    `videos/chunk-000/<feature>/episode_000000.mp4`), the episodes in `meta/episodes.jsonl`, info.json's v2.1
    path templates. Frames are copied row for row; each episode's video frames are decoded from the v3.0 file
    and encoded again (MPEG-4 part 2), from time 0."""
    import json

    import av
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    info = json.loads((v30 / "meta" / "info.json").read_text())
    v30_video = info["video_path"]  # where LeRobot's writer put each episode's video
    videos = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    episodes = [row for f in sorted((v30 / "meta" / "episodes").glob("*/*.parquet"))
                for row in pq.read_table(f).to_pylist()]
    frames = pa.concat_tables([pq.read_table(f) for f in sorted((v30 / "data").glob("*/*.parquet"))])
    (dest / "meta").mkdir(parents=True)
    for key in ("data_files_size_in_mb", "video_files_size_in_mb"):
        info.pop(key, None)
    info.update(codebase_version="v2.1", chunks_size=1000, total_chunks=1,
                data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4")
    (dest / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    rows = [{"episode_index": e["episode_index"], "tasks": list(e.get("tasks") or []), "length": e["length"]}
            for e in episodes]
    (dest / "meta" / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    for e in episodes:
        index = e["episode_index"]
        data = dest / "data" / "chunk-000" / f"episode_{index:06d}.parquet"
        data.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(frames.filter(pc.equal(frames["episode_index"], index)), data)
        for key in videos:
            source = v30 / v30_video.format(video_key=key, chunk_index=e[f"videos/{key}/chunk_index"],
                                            file_index=e[f"videos/{key}/file_index"])
            target = dest / "videos" / "chunk-000" / key / f"episode_{index:06d}.mp4"
            target.parent.mkdir(parents=True, exist_ok=True)
            start = e[f"videos/{key}/from_timestamp"]
            with av.open(str(source)) as src:
                stream = src.streams.video[0]
                picked = [f.to_ndarray(format="rgb24") for f in src.decode(stream)
                          if start - 0.5 / FPS <= float(f.pts * stream.time_base) < start + (e["length"] - 0.5) / FPS]
            _encode(target, picked)
    return dest


def reencode(path: Path, rate: int) -> None:
    """The video at `path` with the same frames at `rate` fps (another rate than its info.json's)."""
    import av

    with av.open(str(path)) as src:
        frames = [f.to_ndarray(format="rgb24") for f in src.decode(src.streams.video[0])]
    _encode(path, frames, rate)


def _encode(path: Path, frames: list[np.ndarray], rate: int = FPS) -> None:
    from fractions import Fraction

    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=rate)
        stream.width, stream.height, stream.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        stream.time_base = Fraction(1, rate)
        for i, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = i
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))


if __name__ == "__main__":
    _write(Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))
