"""The training store: entries whole or absent, corrupt ones retrained, and searches that share trainings."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from mil_tune.store import MANIFEST, PolicyStore, file_digest, store_key
from tests.helpers import search

EPOCH = {"epoch": 1, "train_loss": 0.5, "holdout_loss": 0.4, "best_holdout": 0.4, "best_epoch": 1, "val_loss": None}
FIT = {"epochs": 3, "best_epoch": 1, "best_holdout": 0.4, "samples": 120, "train_s": 1.5, "history": [EPOCH]}
TOY_FAST = {"train__max_epochs": 12, "evaluation__episodes": 10, "store__enabled": True}
RANDOM3 = {"search__searcher": "random", "search__num_samples": 3}


def _files(tmp_path, payload: bytes = b"weights"):
    d = tmp_path / "src"
    d.mkdir(exist_ok=True)
    (d / "policy.pt").write_bytes(payload)
    return d


def test_an_entry_round_trips_and_a_second_writer_is_harmless(tmp_path):
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1, 0), "none", 7)
    assert store.get(key, tmp_path) is None and len(store) == 0
    store.put(key, _files(tmp_path), FIT)
    store.put(key, _files(tmp_path, b"other"), {**FIT, "epochs": 9})  # same key, same training: the first one stays
    out = tmp_path / "out"
    out.mkdir()
    hit = store.get(key, out)
    assert hit is not None and hit.fit == FIT and (out / "policy.pt").read_bytes() == b"weights"
    assert len(store) == 1 and not [p for p in (tmp_path / "store").iterdir() if p.name.endswith(".partial")]


def test_keys_differ_in_every_part():
    base = store_key("data", (1, 0), "none", 7)
    assert len({base, store_key("other", (1, 0), "none", 7), store_key("data", (1, 1), "none", 7),
                store_key("data", (1, 0), "dropout", 7), store_key("data", (1, 0), "none", 8)}) == 5
    assert store_key("data", [1, 0], "none", 7) == base


def test_a_corrupt_entry_is_reported_removed_and_missed(tmp_path, capsys):
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1,), "none", 0)
    store.put(key, _files(tmp_path), FIT)
    (tmp_path / "store" / key / "policy.pt").write_bytes(b"weightz")  # flipped bytes on disk
    assert store.get(key, tmp_path) is None
    assert "corrupt" in capsys.readouterr().err and not (tmp_path / "store" / key).exists()


@pytest.mark.parametrize("manifest", [{}, [], {"files": 3, "fit": {}}, {"files": {}}])
def test_a_manifest_of_the_wrong_shape_is_said_in_words(manifest, tmp_path, capsys):
    """A manifest replaced by `{}` was reported as "corrupt ('files')", a KeyError's repr."""
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1,), "none", 0)
    store.put(key, _files(tmp_path), FIT)
    (tmp_path / "store" / key / MANIFEST).write_text(json.dumps(manifest))
    assert store.get(key, tmp_path) is None
    assert (f"training store: entry {key} is corrupt (its manifest is not a record of files and a fit); removed "
            "and trained again") in capsys.readouterr().err


BAD_FITS = {"empty": {}, "epochs-text": {**FIT, "epochs": "many"}, "not-a-mapping": [3],
            "epochs-true": {**FIT, "epochs": True}, "history-text": {**FIT, "history": "long"},
            "epoch-field-missing": {**FIT, "history": [{"epoch": 1}]},
            "epoch-loss-text": {**FIT, "history": [{**EPOCH, "train_loss": "low"}]}}


@pytest.mark.parametrize("fit", BAD_FITS.values(), ids=list(BAD_FITS))
def test_an_entry_whose_fit_record_is_damaged_is_corrupt_not_a_failed_training(fit, tmp_path, capsys):
    """Its files match their checksums, but its fit record is not what `fit_record` writes: it used to reach
    the trainable, which failed on it, so the stored mask counted as a failed training (an inf loss)."""
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1,), "none", 0)
    store.put(key, _files(tmp_path), FIT)
    manifest = json.loads((tmp_path / "store" / key / MANIFEST).read_text())
    (tmp_path / "store" / key / MANIFEST).write_text(json.dumps({**manifest, "fit": fit}))
    out = tmp_path / "out"
    out.mkdir()
    assert store.get(key, out) is None
    assert "its fit record" in capsys.readouterr().err and not (tmp_path / "store" / key).exists()


@pytest.mark.parametrize("name", ["../payload", "/tmp/payload", "sub/policy.pt", "..", ""])
def test_a_manifest_naming_a_file_outside_its_entry_writes_nothing_outside(name, tmp_path, capsys):
    """File names come from the manifest, which anyone who writes to a shared store can forge (checksums
    included): each must be a plain name in the entry, or the copy would land outside the scratch folder."""
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1,), "none", 0)
    store.put(key, _files(tmp_path), FIT)
    (tmp_path / "store" / "payload").write_bytes(b"forged")
    digest = hashlib.sha256(b"forged").hexdigest()
    (tmp_path / "store" / key / MANIFEST).write_text(json.dumps({"files": {name: digest}, "fit": FIT}))
    into = tmp_path / "scratch" / "inner"
    into.mkdir(parents=True)
    assert store.get(key, into) is None
    assert "not a file of the entry" in capsys.readouterr().err
    assert list((tmp_path / "scratch").rglob("*")) == [into]


def test_an_unfinished_entry_is_not_there(tmp_path):
    """A writer that died before its manifest leaves nothing a reader loads."""
    store = PolicyStore.open(tmp_path / "store")
    key = store_key("data", (1,), "none", 0)
    (tmp_path / "store" / key).mkdir()
    (tmp_path / "store" / key / "policy.pt").write_bytes(b"half")
    assert store.get(key, tmp_path) is None
    store.put(key, _files(tmp_path), FIT)  # a writer that finishes replaces what was left
    out = tmp_path / "out"
    out.mkdir()
    assert (hit := store.get(key, out)) is not None and hit.fit == FIT
    (tmp_path / "store" / key / MANIFEST).write_text("{not json")
    assert store.get(key, tmp_path) is None and not (tmp_path / "store" / key).exists()


def test_file_digest_is_the_content(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.write_bytes(b"x" * 3_000_000)
    b.write_bytes(b"x" * 3_000_000)
    assert file_digest(a) == file_digest(b)
    b.write_bytes(b"x" * 2_999_999 + b"y")
    assert file_digest(a) != file_digest(b)


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("store-cache")


@pytest.fixture(scope="module")
def first(ray_session, shared_cache, tmp_path_factory):
    """A toy search of three seeded random masks (and the oracle's among them): the store fills."""
    return search("toy", tmp_path_factory.mktemp("first") / "run", shared_cache, **RANDOM3, **TOY_FAST)


def test_a_search_under_another_loss_trains_nothing_and_decides_as_a_fresh_one(first, shared_cache, tmp_path):
    rescored = search("toy", tmp_path / "rescored", shared_cache, validation__loss="dynamics", **RANDOM3, **TOY_FAST)
    assert first["trainings"] == first["trials"] and first["from_store"] == 0
    assert rescored["trainings"] == 0 and rescored["from_store"] == rescored["trials"] > 0
    assert all(t["from_store"] for t in rescored["trial_table"])
    fresh = search("toy", tmp_path / "fresh", shared_cache, validation__loss="dynamics", **RANDOM3,
                   **{**TOY_FAST, "store__enabled": False})
    assert fresh["from_store"] == 0 and fresh["trainings"] == fresh["trials"]
    # A list searcher's history follows the order its concurrent trials ended in, which nothing fixes: the
    # decision and every mask's loss are what must agree.
    assert rescored["mask"] == fresh["mask"] and rescored["val_loss"] == fresh["val_loss"]
    assert {t["mask"]: t["val_loss"] for t in rescored["trial_table"]} == \
        {t["mask"]: t["val_loss"] for t in fresh["trial_table"]}
    assert {**rescored["test"], "from_store": 0} == fresh["test"]  # a test read back is the test rolled out


def test_a_search_trains_only_what_the_store_lacks(first, shared_cache, tmp_path):
    """A second repeat of a stored mask: repeat 0 comes from the store, repeat 1 (another seed) is trained."""
    mask = first["trial_table"][0]["mask"]
    two = search("toy", tmp_path / "two", shared_cache, search__searcher="fixed", search__repeats=2,
                 search__mask=mask, **TOY_FAST)
    by_repeat = {t["repeat"]: t["from_store"] for t in two["trial_table"]}
    assert by_repeat == {0: True, 1: False} and two["trainings"] == 1 and two["from_store"] == 1


def test_stored_policies_load_without_code(first, shared_cache):
    """Entries hold weights and a plain spec: torch's weights-only loader reads every one."""
    root = shared_cache / "policies"
    entries = [p for p in root.iterdir() if (p / MANIFEST).exists()]
    assert len(entries) >= first["trials"]
    for entry in entries:
        torch.load(entry / "policy.pt", map_location="cpu", weights_only=True)
        assert json.loads((entry / MANIFEST).read_text())["fit"]["epochs"] > 0


class _RunsCode:
    """A pickle that would run a command when loaded by an unsafe loader."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


def test_an_entry_that_matches_its_checksums_but_does_not_load_is_trained_again(first, shared_cache, tmp_path):
    """A policy file forged with its manifest's checksums fixed (or written broken) is neither loaded nor
    run, nor scored as a failed training: it is removed and trained again, and the search decides as ever."""
    import hashlib
    import pickle
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(shared_cache, cache)
    mask = first["trial_table"][0]["mask"]
    marker = tmp_path / "ran"
    for entry in (p for p in (cache / "policies").iterdir() if (p / MANIFEST).exists()):
        forged = pickle.dumps(_RunsCode(marker))
        (entry / "policy.pt").write_bytes(forged)
        manifest = json.loads((entry / MANIFEST).read_text())
        manifest["files"]["policy.pt"] = hashlib.sha256(forged).hexdigest()
        (entry / MANIFEST).write_text(json.dumps(manifest))
    again = search("toy", tmp_path / "again", cache, search__searcher="fixed", search__mask=mask, **TOY_FAST)
    assert not marker.exists()
    assert again["trainings"] == 1 and again["from_store"] == 0 and not again["failed_trials"]
    original = next(t for t in first["trial_table"] if t["mask"] == mask)
    assert again["val_loss"] == original["val_loss"]  # the same seed, trained again: the same policy
    # said in the trial's record and console line: the store's own line is printed in a Ray worker, unseen
    record = json.loads((Path(again["output"]) / "trials.jsonl").read_text().splitlines()[0])
    assert record["store_note"].startswith("training store: entry ") and "its policy does not load" in \
        record["store_note"]
