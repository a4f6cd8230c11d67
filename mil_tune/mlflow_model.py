"""The chosen mask's policy as an MLflow model of the search's parent run.

It is a pyfunc model with this module as its loader (no pickled Python object: the model's files are the
policy's weights and plain spec, read with `torch.load(weights_only=True)`). Loading it needs mil_tune
installed:

    model = mlflow.pyfunc.load_model("models:/<model_id>")     # the id is in summary.json's mlflow.model_id
    actions = model.predict({"pos": pos, "vel": vel, ...})      # the steps of one trajectory, in order

The input holds one array per obs key, whose rows are consecutive steps of one trajectory (the LSTM head
runs them in `seq_len` windows, as in training; the MLP head treats each row alone).
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec

FLAVOUR_MODULE = "mil_tune.mlflow_model"


class PolicyModel:
    """What `mlflow.pyfunc.load_model` hands back (wrapped): obs arrays in, actions out."""

    def __init__(self, policy_dir: str) -> None:
        from mil_tune.policy.checkpoint import load_policy

        self.policy = load_policy(policy_dir)
        self.keys = [k for m in self.policy.modalities for k in m.keys]

    def predict(self, model_input: Mapping[str, Any], params: dict[str, Any] | None = None) -> np.ndarray:
        from mil_tune.data import Split
        from mil_tune.validation import predict_actions

        obs = {k: np.asarray(model_input[k]) for k in self.keys}
        steps = len(next(iter(obs.values())))
        split = Split("input", Path("-"), obs, {}, np.zeros((steps, self.policy.action_dim), np.float32),
                      np.array([0]), np.array([steps]), {})
        return predict_actions(self.policy, split).numpy()


def _load_pyfunc(data_path: str) -> PolicyModel:  # MLflow's loader-module entry point
    return PolicyModel(data_path)


def _signature(policy_dir: Path) -> ModelSignature:
    from mlflow.models import ModelSignature
    from mlflow.types import Schema, TensorSpec

    from mil_tune.data import Kind
    from mil_tune.policy.checkpoint import load_policy

    policy = load_policy(policy_dir)
    inputs: list[ColSpec | TensorSpec] = [
        TensorSpec(np.dtype(np.uint8 if f.kind is Kind.RGB else np.float32), (-1, *f.shape), name=k)
        for k, f in policy.features.items()]
    outputs: list[ColSpec | TensorSpec] = [TensorSpec(np.dtype(np.float32), (-1, policy.action_dim), name="actions")]
    return ModelSignature(Schema(inputs), Schema(outputs))


def log_policy_model(client: Any, experiment_id: str, run_id: str, policy_dir: str | Path,
                     name: str = "policy") -> str:
    """Save the policy in `policy_dir` as a pyfunc model, log it as a model of run `run_id`; its id."""
    import mlflow.pyfunc
    import torch
    from mlflow.entities import LoggedModelOutput

    model = client.create_logged_model(experiment_id, name=name, source_run_id=run_id, model_type="policy")
    try:
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            # MLflow suggests an input example; the signature already types every input.
            warnings.filterwarnings("ignore", message=".*input example was not provided.*")
            out = Path(tmp) / "model"
            mlflow.pyfunc.save_model(str(out), loader_module=FLAVOUR_MODULE, data_path=str(policy_dir),
                                     signature=_signature(Path(policy_dir)),
                                     pip_requirements=[f"torch>={torch.__version__.split('+')[0]}", "numpy",
                                                       "mil_tune"])
            client.log_model_artifacts(model.model_id, str(out))
    except Exception:
        client.finalize_logged_model(model.model_id, "FAILED")
        raise
    client.finalize_logged_model(model.model_id, "READY")
    client.log_outputs(run_id, [LoggedModelOutput(model.model_id, 0)])
    return model.model_id


__all__ = ["PolicyModel", "log_policy_model"]
