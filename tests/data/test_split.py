"""mil_tune.data.split: a split's content digest."""

from __future__ import annotations

import numpy as np

from mil_tune import store
from mil_tune.data import Hdf5Source, write_split
from mil_tune.data.hdf5 import read_hdf5_split
from tests.helpers import demos


def test_a_split_is_hashed_once_however_often_its_digest_is_asked(tmp_path, monkeypatch):
    """The store key, the run folder and MLflow each asked, and each read the whole file again: three
    passes over an own dataset of gigabytes before the first trial. A subset is hashed apart."""
    path = write_split(tmp_path / "train.hdf5", demos(4))
    split = read_hdf5_split("train", Hdf5Source(path), ["eef_pos"], ())
    calls = []
    real = store.file_digest
    monkeypatch.setattr(store, "file_digest", lambda p: calls.append(p) or real(p))
    assert split.content_digest() == split.content_digest() == split.content_digest() == real(path)
    assert calls == [path]
    part = split.select_demos(np.array([0, 1]), "part")
    assert part.content_digest() != split.content_digest() and len(calls) == 2
