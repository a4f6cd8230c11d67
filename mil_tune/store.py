"""The training store: each trained policy kept once, by everything it depends on, for every search,
method and study on the same data to reuse.

The inner loop does not depend on the validation loss (early stopping uses held-out *training* demos) and
the training seed depends only on the experiment's seed and the repeat, so MIL, MIL-aug, MIL-online,
BC-NoMask and OracleMask train the same (mask, seed) policies, and so does a search re-run with another
rule, eps or loss. A stored policy is re-scored under whichever loss the caller needs.

    store = PolicyStore.open("runs/cache/policies")
    key = store_key(data_key, mask=(1, 1, 0), variant="none", seed=1234)
    hit = store.get(key, into=scratch)     # the entry's files copied into `scratch`, and its fit record; or None
    store.put(key, policy_dir, fit)        # atomic; a second writer of the same key is harmless

An entry is a folder of files and a manifest with their SHA-256, written last: an entry whose manifest
is missing is not there yet, and one whose files do not match it is reported, removed and retrained,
never loaded. Policies load with `torch.load(weights_only=True)`; one whose files match but do not load
(written so, or forged with its checksums) is removed and retrained too. The root is a local path or a URI
(`s3://`, `gs://`, `file://`) that every node of a cluster reads, through pyarrow's filesystems.

The store keeps each policy's closed-loop test results too (`tests/`, by `test_key`): the methods of a
comparison test the same policies (OracleMask's is MIL's when MIL ends at the oracle; MIL-aug's mask is
often MIL's), and a test of 50 simulated episodes costs minutes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import sys
import tempfile
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mil_tune.checks import is_plain_name
from mil_tune.fields import is_json, spec, to_plain
from mil_tune.locks import turn

MANIFEST = "manifest.json"
STORE_VERSION = 1  # bump when what an entry holds changes: older entries are then not found
TEST_RESULTS = "tests"  # the store's folder of closed-loop test results, one JSON file per (policy, test)
CLAIMS = ".claims"  # lock files of the trainings under way (a dot folder: no entry)


@spec
class StoreSpec:
    """The training store: `enabled` (default on; `--no-store` turns it off for one run) and `path`, a
    folder or URI every node reads (default: `<resources.storage>/policies` where a storage is set, else
    `policies` under the dataset cache). A relative path is relative to the working directory, as
    `--output` is: it says where results go, unlike `data`'s inputs, which are relative to the YAML."""

    enabled: bool = True
    path: str | None = None


def file_digest(path: Path, digits: int = 16) -> str:
    """A file's SHA-256, its first `digits` hex digits: 16 name a split in the store and in MLflow, 64 (all)
    an experiment file in a run's `run.json`."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()[:digits]


def store_key(data_key: str, mask: Sequence[int], variant: str, seed: int) -> str:
    """The entry of one training: the data and specs it was trained from (`data_key`), the mask, the
    training variant and the training seed."""
    blob = json.dumps({"v": STORE_VERSION, "data": data_key, "mask": [int(b) for b in mask], "variant": variant,
                       "seed": int(seed)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def test_key(policy_digest: str, test: Mapping[str, Any]) -> str:
    """The result of one closed-loop test of one policy: the policy's content (`policy_digest`, so a policy
    copied into another search's folder is the same one) and everything else the test depends on."""
    blob = json.dumps(to_plain({"v": STORE_VERSION, "policy": policy_digest, "test": test}), sort_keys=True,
                      default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def data_key(train_digest: str, features: Mapping[str, Any], modalities: Any, policy: Any, train: Any) -> str:
    """What every policy of a search depends on beyond its mask and seed: the train split's content, the
    obs features (kinds, shapes), the modalities, and the policy and inner-loop specs."""
    blob = json.dumps(to_plain({"train": train_digest, "features": features, "modalities": modalities,
                                "policy": policy, "train_spec": train}), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass(frozen=True)
class Stored:
    """A stored training: the policy's folder (read from a local copy) and its fit record."""

    policy_dir: Path
    fit: dict[str, Any]


class PolicyStore:
    """Trained policies by key, on a local path or any filesystem pyarrow reaches."""

    def __init__(self, uri: str) -> None:
        from pyarrow import fs as pafs

        self.uri = uri
        self.fs, self.root = pafs.FileSystem.from_uri(uri if "://" in uri else str(Path(uri).resolve()))
        self.fs.create_dir(self.root, recursive=True)
        self.discarded: list[str] = []  # what `discard` said, for a trial to say it where stderr is not seen

    @classmethod
    def open(cls, uri: str | Path) -> PolicyStore:
        return cls(str(uri))

    def _path(self, *parts: str) -> str:
        return "/".join([self.root.rstrip("/"), *parts])

    def _read(self, path: str) -> bytes:
        with self.fs.open_input_stream(path) as f:
            return bytes(f.read())

    def _write(self, path: str, data: bytes) -> None:
        with self.fs.open_output_stream(path) as f:
            f.write(data)

    def get(self, key: str, into: Path) -> Stored | None:
        """The entry `key` copied into the folder `into`, or None (absent, unfinished, or corrupt: a corrupt
        entry is reported on stderr and removed, so the caller trains it again)."""
        from pyarrow import fs as pafs

        if self.fs.get_file_info(self._path(key, MANIFEST)).type != pafs.FileType.File:
            return None
        try:
            manifest = json.loads(self._read(self._path(key, MANIFEST)))
            if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict) or "fit" not in manifest:
                raise ValueError("its manifest is not a record of files and a fit")
            for name, digest in manifest["files"].items():
                if not is_plain_name(name):
                    raise ValueError(f"its manifest names {str(name)[:60]!r}, not a file of the entry")
                data = self._read(self._path(key, name))
                if hashlib.sha256(data).hexdigest() != digest:
                    raise ValueError(f"{name} does not match its checksum")
                (into / name).write_bytes(data)
            return Stored(into, checked_fit_record(manifest["fit"]))
        except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
            self.discard(key, str(e))
            return None

    def discard(self, key: str, why: str) -> None:
        """Remove the corrupt entry `key`, saying so on stderr: its caller trains it again."""
        self.discarded.append(f"training store: entry {key} is corrupt ({why}); removed and trained again")
        print(f"mil_tune: {self.discarded[-1]}", file=sys.stderr, flush=True)
        self.fs.delete_dir_contents(self._path(key), missing_dir_ok=True)
        self.fs.delete_dir(self._path(key))

    def claim(self, key: str) -> contextlib.AbstractContextManager[None]:
        """This process's turn to train `key`. On a local store a process that is training it is waited for,
        and its entry is then there to read: two searches sharing a cache trained the same policies twice.
        An object store has no lock to wait on; two writers of one key are harmless there (`put`)."""
        from pyarrow import fs as pafs

        if not isinstance(self.fs, pafs.LocalFileSystem):
            return contextlib.nullcontext()
        return turn(Path(self._path(CLAIMS, f"{key}.lock")))

    def put(self, key: str, files: Path, fit: dict[str, Any]) -> None:
        """Store the files of folder `files` and the fit record under `key`. The entry appears whole: its
        files go to a private folder, the manifest last, then one rename (on object stores, where a rename
        copies, the manifest written last still marks the entry complete)."""
        from pyarrow import fs as pafs

        final = self._path(key)
        if self.fs.get_file_info(self._path(key, MANIFEST)).type == pafs.FileType.File:
            return  # another search stored it first: same key, same training
        partial = self._path(f".{key}.{uuid.uuid4().hex}.partial")
        self.fs.create_dir(partial, recursive=True)
        digests = {}
        for p in sorted(files.iterdir()):
            data = p.read_bytes()
            self._write(f"{partial}/{p.name}", data)
            digests[p.name] = hashlib.sha256(data).hexdigest()
        manifest = {"version": STORE_VERSION, "key": key, "files": digests, "fit": fit}
        self._write(f"{partial}/{MANIFEST}", json.dumps(manifest).encode())
        if self.fs.get_file_info(final).type == pafs.FileType.Directory:  # a folder left without a manifest
            self.fs.delete_dir(final)
        try:
            self.fs.move(partial, final)
        except OSError:  # the key appeared meanwhile (another writer): keep theirs
            self.fs.delete_dir_contents(partial, missing_dir_ok=True)
            self.fs.delete_dir(partial)

    def get_result(self, key: str) -> dict[str, Any] | None:
        """The test result `key` (`test_key`), or None: absent, or corrupt (reported, removed, tested again)."""
        from pyarrow import fs as pafs

        path = self._path(TEST_RESULTS, f"{key}.json")
        if self.fs.get_file_info(path).type != pafs.FileType.File:
            return None
        try:
            result = json.loads(self._read(path))
            if not isinstance(result, dict) or not isinstance(result.get("episodes"), int):
                raise ValueError("not a test result")
            return result
        except (OSError, ValueError, RecursionError) as e:
            print(f"mil_tune: training store: test result {key} is corrupt ({e}); removing it and testing again",
                  file=sys.stderr, flush=True)
            self.fs.delete_file(path)
            return None

    def put_result(self, key: str, result: Mapping[str, Any]) -> None:
        """Keep a test result under `key`; it appears whole (written aside, then renamed)."""
        self.fs.create_dir(self._path(TEST_RESULTS), recursive=True)
        partial = self._path(TEST_RESULTS, f".{key}.{uuid.uuid4().hex}.partial")
        self._write(partial, json.dumps(result).encode())
        self.fs.move(partial, self._path(TEST_RESULTS, f"{key}.json"))  # a second writer's: the same result

    def __len__(self) -> int:
        """How many trainings the store holds."""
        from pyarrow import fs as pafs

        infos = self.fs.get_file_info(pafs.FileSelector(self.root, allow_not_found=True))
        return sum(i.type == pafs.FileType.Directory and not i.base_name.startswith(".")
                   and i.base_name != TEST_RESULTS for i in infos)


def fit_record(fit: Any) -> dict[str, Any]:
    """A `bc.FitResult` without its policy, as JSON: what a reuse reports in the trained one's place."""
    return {"epochs": fit.epochs, "best_epoch": fit.best_epoch, "best_holdout": fit.best_holdout,
            "samples": fit.samples, "train_s": fit.train_s,
            "history": [dataclasses.asdict(h) | {"val_loss": None} for h in fit.history]}


FIT_COUNTS = ("epochs", "best_epoch", "samples")
FIT_NUMBERS = ("best_holdout", "train_s")
EPOCH_FIELDS = {"epoch": int, "best_epoch": int, "train_loss": float, "holdout_loss": float, "best_holdout": float,
                "val_loss": float}


def checked_fit_record(fit: Any) -> dict[str, Any]:
    """`fit_record`'s dict as an entry's manifest holds it, field by field; a ValueError naming the first that
    is not what `fit_record` writes (the entry is then corrupt: removed and trained again, never scored)."""
    if not isinstance(fit, dict):
        raise ValueError(f"its fit record is a {type(fit).__name__}, not a mapping")
    for name in (*FIT_COUNTS, *FIT_NUMBERS):
        if not is_json(fit.get(name), int if name in FIT_COUNTS else float):
            raise ValueError(f"its fit record's {name!r} is {str(fit.get(name))[:40]!r}, not a number")
    history = fit.get("history")
    if not isinstance(history, list) or not all(isinstance(h, dict) and set(h) == set(EPOCH_FIELDS) for h in history):
        raise ValueError("its fit record's 'history' is not a list of epochs")
    for h in history:
        for name, kind in EPOCH_FIELDS.items():
            if not (is_json(h[name], kind) or (name == "val_loss" and h[name] is None)):
                raise ValueError(f"its fit record's epoch {name!r} is {str(h[name])[:40]!r}, not a number")
    return dict(fit)


def scratch_dir() -> tempfile.TemporaryDirectory[str]:
    return tempfile.TemporaryDirectory(prefix="mil_tune-store-")


__all__ = ["TEST_RESULTS", "PolicyStore", "StoreSpec", "Stored", "checked_fit_record", "data_key", "file_digest",
           "fit_record", "scratch_dir", "store_key", "test_key"]
