"""The logged policy loads and predicts in a process where mil_tune is not importable, from the code and
the requirements the model carries."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import torch
from mlflow.tracking import MlflowClient

from mil_tune.data import Feature, Kind, Modality
from mil_tune.mlflow_model import REQUIREMENTS, PolicyModel, log_policy_model
from mil_tune.policy import MaskedPolicy, PolicyConfig
from mil_tune.policy.checkpoint import save_policy

# Imported where installed, and skipped where not (torch.utils.data tries dill, mako tries pygments).
OPTIONAL = {"dill", "pygments"}
MODS = (Modality("proprio", ("pos",)), Modality("cam", ("image",)))
FEATS = {"pos": Feature("pos", Kind.LOW_DIM, (3,)), "image": Feature("image", Kind.RGB, (16, 16, 3))}

# Run with -I -S (no cwd, PYTHONPATH, user site or .pth files: so not the editable install of mil_tune),
# then only the interpreter's site-packages on sys.path: every third-party package, and no mil_tune.
ISOLATED = """
import importlib.util, json, sys
sys.path.append({site!r})
assert importlib.util.find_spec("mil_tune") is None, "mil_tune is importable before the model loads"
import mlflow.pyfunc, numpy as np
obs = dict(np.load({obs!r}))
before = {{m.split(".")[0] for m in sys.modules}}
model = mlflow.pyfunc.load_model("models:/{model_id}")
actions = model.predict(obs)
import mil_tune
print(json.dumps({{"actions": actions.tolist(), "mil_tune": mil_tune.__file__,
                  "new_modules": sorted({{m.split(".")[0] for m in sys.modules}} - before)}}))
"""


def _policy(tmp_path: Path, head: str) -> Path:
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 1), PolicyConfig(head=head, seq_len=3))
    out = tmp_path / f"policy-{head}"
    out.mkdir()
    save_policy(policy, out)
    return out


def _closure(names: set[str]) -> set[str]:
    """The distributions `names` install, their dependencies included (normalised names)."""
    from importlib.metadata import PackageNotFoundError, requires

    seen: set[str] = set()
    todo = {_norm(n) for n in names}
    while todo:
        name = todo.pop()
        seen.add(name)
        try:
            reqs = requires(name) or []
        except PackageNotFoundError:
            continue
        todo |= {_norm(re.split(r"[\s;<>=!~\[(]", r, maxsplit=1)[0]) for r in reqs if "extra ==" not in r} - seen
    return seen


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _isolated_predict(tmp_path: Path, uri: str, model_id: str, obs: dict[str, np.ndarray]) -> dict:
    np.savez(tmp_path / "obs.npz", **obs)
    code = ISOLATED.format(site=sysconfig.get_paths()["purelib"], model_id=model_id, obs=str(tmp_path / "obs.npz"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "MLFLOW_"))}
    out = subprocess.run([sys.executable, "-I", "-S", "-c", code], capture_output=True, text=True, timeout=180,
                         cwd=tmp_path, env={**env, "MLFLOW_TRACKING_URI": uri})
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_logged_policy_predicts_where_mil_tune_is_not_importable(tmp_path):
    """Logged with its code, signature, input example and requirements; loaded through models:/<id> in a
    process that cannot import the project, it predicts what the policy predicts here, and every package
    its loading imported is one the model's requirements install."""
    from importlib.metadata import packages_distributions

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp_id = client.create_experiment("m", artifact_location=(tmp_path / "artifacts").as_uri())
    run = client.create_run(exp_id).info.run_id
    policy_dir = _policy(tmp_path, "lstm")
    model_id = log_policy_model(client, uri, exp_id, run, policy_dir)

    model = client.get_logged_model(model_id)
    assert str(model.status) == "READY" and model.source_run_id == run
    assert [o.model_id for o in client.get_run(run).outputs.model_outputs] == [model_id]
    files = Path(urlparse(model.artifact_location).path)
    assert (files / "code" / "mil_tune" / "mlflow_model.py").is_file() and (files / "input_example.json").is_file()
    mlmodel = (files / "MLmodel").read_text()
    assert "signature:" in mlmodel and '"name": "image"' in mlmodel
    assert "loader_module: mil_tune.mlflow_model" in mlmodel
    pinned = {_norm(line.split("==")[0]) for line in (files / "requirements.txt").read_text().split()}
    assert {_norm(r) for r in REQUIREMENTS} | {"mlflow"} <= pinned and "mil-tune" not in pinned

    rng = np.random.default_rng(0)
    obs = {"pos": rng.normal(size=(7, 3)).astype(np.float32),
           "image": rng.integers(0, 255, (7, 16, 16, 3), dtype=np.uint8)}
    got = _isolated_predict(tmp_path, uri, model_id, obs)
    assert got["mil_tune"].startswith(str(tmp_path)), "mil_tune came from the model's code, not the project"
    want = PolicyModel(str(policy_dir)).predict(obs)
    assert want.shape == (7, 2) and np.allclose(np.array(got["actions"]), want, atol=1e-6)

    installs = _closure(pinned)
    dists = packages_distributions()
    third_party = [m for m in got["new_modules"] if m not in sys.stdlib_module_names and m != "mil_tune"
                   and not m.startswith("_") and m not in OPTIONAL]
    missing = [m for m in third_party if not {_norm(d) for d in dists.get(m, [m])} & installs]
    assert third_party and not missing, f"imported but not in the model's requirements: {missing}"


def test_the_logged_model_asks_only_for_the_keys_its_mask_keeps(tmp_path):
    """A policy whose mask drops the camera: the model's signature and input example name `pos` alone, and
    it predicts from `pos` alone what the policy predicts from both (a deployment need not feed the camera)."""
    import mlflow.pyfunc

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp_id = client.create_experiment("m", artifact_location=(tmp_path / "artifacts").as_uri())
    run = client.create_run(exp_id).info.run_id
    torch.manual_seed(0)
    policy = MaskedPolicy(MODS, FEATS, 2, (1, 0), PolicyConfig(head="mlp"))
    (tmp_path / "masked").mkdir()
    save_policy(policy, tmp_path / "masked")
    model_id = log_policy_model(client, uri, exp_id, run, tmp_path / "masked")
    files = Path(urlparse(client.get_logged_model(model_id).artifact_location).path)
    assert '"name": "pos"' in (files / "MLmodel").read_text() and '"image"' not in (files / "MLmodel").read_text()
    assert "image" not in (files / "input_example.json").read_text()

    rng = np.random.default_rng(1)
    both = {"pos": rng.normal(size=(5, 3)).astype(np.float32),
            "image": rng.integers(0, 255, (5, 16, 16, 3), dtype=np.uint8)}
    mlflow.set_tracking_uri(uri)
    try:
        got = mlflow.pyfunc.load_model(f"models:/{model_id}").predict({"pos": both["pos"]})
    finally:
        mlflow.set_tracking_uri(None)
    with torch.no_grad():
        want = policy({k: torch.as_tensor(v) for k, v in both.items()}).numpy()
    assert got.shape == (5, 2) and np.allclose(got, want, atol=1e-6)
