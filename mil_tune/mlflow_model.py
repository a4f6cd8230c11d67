"""The chosen mask's policy as an MLflow model of the search's parent run, loadable where mil_tune is not.

It is a pyfunc model with this module as its loader, logged with `mlflow.pyfunc.log_model`: the model
carries mil_tune's code (`code_paths`, put on `sys.path` when it loads), its requirements (torch, numpy,
h5py, pydantic: what that code imports), a signature (one tensor per obs key, the actions out) and an
input example. No Python object is pickled: its files are the policy's weights and plain spec, read with
`torch.load(weights_only=True)`. So any environment with those packages loads it, without mil_tune:

    mlflow.set_tracking_uri(uri)                                 # summary.json's mlflow.tracking_uri
    model = mlflow.pyfunc.load_model("models:/<model_id>")     # and its mlflow.model_id
    actions = model.predict({"pos": pos, "vel": vel, ...})      # the steps of one trajectory, in order

The input holds one array per obs key the mask keeps (the dropped modalities are not asked for), whose rows
are consecutive steps of one trajectory (the LSTM head runs them in `seq_len` windows, as in training; the
MLP head treats each row alone). Loading runs the code the model carries, as every pyfunc loader module does
(MLflow refuses it where `MLFLOW_ALLOW_MODEL_CODE_EXECUTION=false`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec

    from mil_tune.policy import MaskedPolicy

FLAVOUR_MODULE = "mil_tune.mlflow_model"


class PolicyModel:
    """What `mlflow.pyfunc.load_model` hands back (wrapped): obs arrays in, actions out."""

    def __init__(self, policy_dir: str) -> None:
        from mil_tune.policy.checkpoint import load_policy

        self.policy = load_policy(policy_dir)
        self.keys = self.policy.active_keys()  # a masked modality's keys are neither asked for nor read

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


def signature(policy: MaskedPolicy) -> ModelSignature:
    """One tensor per obs key the policy reads (uint8 images, float32 otherwise; rows are steps), the actions
    out: the modalities its mask drops are not inputs, so a deployment need not feed them."""
    from mlflow.models import ModelSignature
    from mlflow.types import Schema, TensorSpec

    inputs: list[ColSpec | TensorSpec] = [TensorSpec(dtype, (-1, *shape), name=k)
                                          for k, (shape, dtype) in _inputs(policy).items()]
    outputs: list[ColSpec | TensorSpec] = [TensorSpec(np.dtype(np.float32), (-1, policy.action_dim), name="actions")]
    return ModelSignature(Schema(inputs), Schema(outputs))


# The third-party packages the loader imports (mil_tune.policy, .data and .validation), pinned as installed.
REQUIREMENTS = ("torch", "numpy", "h5py", "pydantic")


def requirements() -> list[str]:
    """REQUIREMENTS pinned to the versions installed here (torch without a local build tag such as +cpu)."""
    from importlib.metadata import version

    return [f"{name}=={version(name).split('+')[0]}" for name in REQUIREMENTS]


def input_example(policy: MaskedPolicy, steps: int = 2) -> dict[str, np.ndarray]:
    """A trajectory of `steps` zero observations, one array per obs key read, typed as the signature says."""
    return {k: np.zeros((steps, *shape), dtype) for k, (shape, dtype) in _inputs(policy).items()}


def _inputs(policy: MaskedPolicy) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Each obs key the policy reads, with its per-step shape and dtype: uint8 images, float32 otherwise."""
    from mil_tune.data import Kind

    return {k: (policy.features[k].shape, np.dtype(np.uint8 if policy.features[k].kind is Kind.RGB else np.float32))
            for k in policy.active_keys()}


@contextlib.contextmanager
def tracking_uri(uri: str) -> Iterator[None]:
    """MLflow's fluent tracking URI set to `uri` while the block runs (`mlflow.pyfunc.log_model` logs
    through it), and set back after."""
    import mlflow

    before = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    try:
        yield
    finally:
        mlflow.set_tracking_uri(before)


def log_policy_model(client: Any, uri: str, experiment_id: str, run_id: str, policy_dir: str | Path,
                     name: str = "policy") -> str:
    """Log the policy in `policy_dir` as a pyfunc model of run `run_id` on the server at `uri`; its id."""
    import mlflow.pyfunc
    from mlflow.entities import LoggedModelOutput

    from mil_tune.policy.checkpoint import load_policy

    policy = load_policy(policy_dir)
    model = client.create_logged_model(experiment_id, name=name, source_run_id=run_id, model_type="policy")
    try:
        with tracking_uri(uri):
            mlflow.pyfunc.log_model(name=name, model_id=model.model_id, loader_module=FLAVOUR_MODULE,
                                    data_path=str(policy_dir), code_paths=[str(Path(__file__).parent)],
                                    signature=signature(policy), input_example=input_example(policy),
                                    pip_requirements=requirements())
    except Exception:
        client.finalize_logged_model(model.model_id, "FAILED")
        raise
    client.finalize_logged_model(model.model_id, "READY")
    client.log_outputs(run_id, [LoggedModelOutput(model.model_id, 0)])
    return model.model_id


__all__ = ["REQUIREMENTS", "PolicyModel", "input_example", "log_policy_model", "requirements", "signature"]
