"""Bookshelf task: camera properties, split pairings, expert, determinism, caching, preview."""

from __future__ import annotations

from collections import Counter

import h5py
import numpy as np
import pytest

from mil_tune.data import load_dataset
from mil_tune.data.spec import Kind
from mil_tune.tasks import bookshelf as B
from mil_tune.tasks.bookshelf import PAIRINGS, BookshelfReach
from tests.helpers import split_digests

SMALL = dict(n_train=6, n_val=4, n_test=3, horizon=30, image_size=32, workers=1)


@pytest.fixture(scope="module")
def task() -> BookshelfReach:
    return BookshelfReach(**SMALL)


@pytest.fixture(scope="module")
def prepared(task, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return cache, task.prepare(cache, seed=3, progress=False)


@pytest.fixture(scope="module")
def scene(task):
    s = B.Scene(task.options.image_size, task.options.label_size)
    s.reset_arm(B.START_EEF)
    yield s
    s.close()


def _images(scene, standing, lying, size=None):
    scene.set_covers(standing, lying)
    return scene.render(size)


@pytest.mark.parametrize("size", [32, 84])
def test_top_camera_never_sees_the_standing_cover(scene, size):
    for lying in range(3):
        tops = [_images(scene, s, lying, size)[0] for s in range(3)]
        for t in tops[1:]:
            assert np.array_equal(t, tops[0])
    # Also a cover of an unrelated colour, not just the three labels.
    base = _images(scene, 0, 0, size)[0]
    scene.set_colour(scene.stand_cover, (0.0, 0.0, 0.0))
    try:
        assert np.array_equal(scene.render(size)[0], base)
    finally:
        scene.set_colour(scene.stand_cover, B.COVER_BG)


@pytest.mark.parametrize("size", [32, 84])
def test_side_camera_never_sees_the_lying_cover(scene, size):
    for standing in range(3):
        sides = [_images(scene, standing, lying, size)[1] for lying in range(3)]
        for s in sides[1:]:
            assert np.array_equal(s, sides[0])


def test_each_camera_sees_its_own_cover(scene):
    tops = [_images(scene, 0, lying)[0] for lying in range(3)]
    sides = [_images(scene, s, 0)[1] for s in range(3)]
    for imgs in (tops, sides):
        for i in range(3):
            for j in range(i + 1, 3):
                assert not np.array_equal(imgs[i], imgs[j])
    # The spurious cue is the big one: the lying cover fills far more of the top view than the label of
    # the side view.
    changed_top = (tops[0] != tops[1]).any(-1).mean()
    changed_side = (sides[0] != sides[1]).any(-1).mean()
    assert changed_top > 3 * changed_side


def test_data_config_and_shapes(task, prepared):
    _, cfg = prepared
    assert cfg.oracle() == (0, 1, 1)
    assert cfg.names == ("rgb_top", "rgb_side", "proprio")
    ds = load_dataset(cfg, ("train", "val", "test"))
    n = task.options.image_size
    assert ds.features["top_image"].kind is Kind.RGB and ds.features["top_image"].shape == (n, n, 3)
    assert ds.features["side_image"].shape == (n, n, 3)
    assert ds.features["joint_pos"].shape == (7,) and ds.features["eef_pos"].shape == (3,)
    assert ds.action_dim == 3
    steps = len(range(0, task.options.horizon, task.options.frame_skip))
    assert ds.train.num_demos == SMALL["n_train"] and set(ds.train.lengths) == {steps}
    assert ds.val.num_demos == SMALL["n_val"] and ds.splits["test"].num_demos == SMALL["n_test"]
    assert np.abs(ds.train.actions).max() <= task.options.max_step + 1e-6


def test_split_pairings(prepared):
    _, cfg = prepared
    attrs = {}
    for split in ("train", "val", "test"):
        with h5py.File(cfg.splits[split], "r") as f:
            attrs[split] = dict(f["data"].attrs)
            demos = [dict(f["data"][d].attrs) for d in f["data"]]
        assert attrs[split]["env"] == split
        assert tuple(attrs[split]["pairing"]) == PAIRINGS[split]
        assert bool(attrs[split]["binding"]) == (split != "test")
        if split != "test":
            for d in demos:
                assert d["lying"] == PAIRINGS[split][d["standing"]]
                assert d["section"] == B.SECTIONS[d["standing"]]
    train, val = PAIRINGS["train"], PAIRINGS["val"]
    assert sorted(train) == sorted(val) == [0, 1, 2]  # bijections
    assert all(train[s] != val[s] for s in range(3))  # a different binding for every standing cover


def test_test_covers_are_independent():
    rng = np.random.default_rng(0)
    pairs = Counter(B.draw_covers(rng, "test") for _ in range(9000))
    assert set(pairs) == {(s, lo) for s in range(3) for lo in range(3)}
    assert all(abs(c / 9000 - 1 / 9) < 0.02 for c in pairs.values())
    for env in ("train", "val"):
        rng = np.random.default_rng(0)
        assert {B.draw_covers(rng, env) for _ in range(300)} == {(s, PAIRINGS[env][s]) for s in range(3)}


@pytest.mark.parametrize("env", ["test", "val"])
def test_expert_succeeds_closed_loop(task, env):
    res = task.evaluate(task.expert_controller(), seed=0, episodes=9, env=env)
    assert res.success_rate == 1.0 and res.episodes == 9
    per = res.details["per_section"]
    assert set(per) == set(B.SECTIONS)
    assert sum(v[1] for v in per.values()) == 9 and all(v[0] == v[1] for v in per.values())


def test_wrong_policy_fails(task):
    class Still:
        reads = None

        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(3)

    assert task.evaluate(Still(), seed=0, episodes=3).success_rate == 0.0


def test_a_test_renders_only_the_cameras_a_policy_reads(task, prepared):
    """A masked camera is not rendered in a closed-loop test, and the episodes are those of a full render."""
    import torch

    from mil_tune.policy import MaskedPolicy, Normalizer, PolicyController

    ds = load_dataset(prepared[1])
    torch.manual_seed(0)
    policy = MaskedPolicy(ds.config.modalities, ds.features, ds.action_dim, (0, 1, 1), normalizer=Normalizer.fit(ds))
    seen: list[set[str]] = []

    class Watching(PolicyController):
        def act(self, obs):
            seen.append(set(obs))
            return super().act(obs)

    lean, full = Watching(policy), Watching(policy)
    full.reads = None
    assert lean.reads == {"side_image", "joint_pos", "eef_pos"}
    episodes = task.run_episodes(lean, 0, "test", range(3))
    assert seen[-1] == {"side_image", "joint_pos", "eef_pos"}
    rendered_all = task.run_episodes(full, 0, "test", range(3))
    assert "top_image" in seen[-1]
    assert episodes == rendered_all
    assert len({e.ret for e in episodes}) == 3  # three different episodes, not one repeated


def test_start_pose_is_settled(scene, task):
    scene.reset_arm(B.START_EEF)
    q0 = scene.joints()
    a = B.expert_action(scene.eef(), 0, task.options)
    scene.move_to(scene.eef() + a)
    assert np.abs(scene.joints() - q0).max() < 0.2  # no wrist flip in the first step
    for section in range(3):
        scene.reset_arm(B.START_EEF)
        for _ in range(task.options.horizon):
            scene.move_to(scene.eef() + B.expert_action(scene.eef(), section, task.options))
        assert np.linalg.norm(scene.eef() - B.section_target(section)) < 1e-3


def test_same_seed_same_data_whatever_the_workers(task, prepared, tmp_path):
    cache, cfg = prepared
    BookshelfReach(**{**SMALL, "workers": 2}).synthesize(tmp_path / "a", seed=3, progress=False)
    assert split_digests(tmp_path / "a") == split_digests(cfg.splits["train"].parent)
    task.synthesize(tmp_path / "b", seed=4, progress=False)
    assert split_digests(tmp_path / "b")["train"] != split_digests(tmp_path / "a")["train"]


def test_prepare_caches(task, prepared, monkeypatch):
    cache, cfg = prepared
    assert (cfg.splits["train"].parent / "COMPLETE").exists()

    def boom(*a, **k):
        raise AssertionError("re-synthesized a cached dataset")

    monkeypatch.setattr(BookshelfReach, "synthesize", boom)
    again = task.prepare(cache, seed=3, progress=False)
    assert again.splits == cfg.splits


def test_preview_writes_pngs(tmp_path):
    paths = B.preview(tmp_path, seed=1, episodes=1, size=48)
    assert len(paths) == 3 and all(p.exists() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


def test_short_end_to_end_search(ray_session, tmp_path):
    """A small Bookshelf through the whole pipeline: coord_descent masks the top camera, the test env scores it."""
    from tests.helpers import search

    opts = dict(SMALL, n_train=80, n_val=10, workers=2)
    s = search("bookshelf", tmp_path / "run", tmp_path / "cache", *[(f"task.options.{k}", v) for k, v in opts.items()],
               evaluation__episodes=12,
               search__rule="cyclic", search__max_passes=1)  # the cheapest search: 4 trainings (the default: toy)
    assert s["modalities"] == ["rgb_top", "rgb_side", "proprio"]
    assert s["mask"]["rgb_top"] == 0
    assert s["trainings"] == 3 + 1
    assert s["test"]["episodes"] == 12 and set(s["test"]["per_section"]) == {"left", "center", "right"}
    assert s["test"]["success_rate"] >= 0.5
    assert (tmp_path / "run" / "plots" / "mask_history.png").exists()
