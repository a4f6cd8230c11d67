"""The order a search opens in: nothing is synthesized or written before every check has answered."""

from __future__ import annotations

import pytest

from mil_tune.errors import ConfigError
from mil_tune.pipeline import session
from tests.helpers import search


def test_a_cluster_that_cannot_be_joined_is_said_before_the_data_is_synthesized(monkeypatch, tmp_path):
    """Joining is the last check of an address that answers like a Ray head (a head of another version, a
    gRPC service that is not Ray): it comes before synthesis, so a refused join leaves no cache behind."""
    joined = []

    def cannot_join(resources, key):
        joined.append(resources.address)
        raise ConfigError(f"resources.address {resources.address}: cannot join the Ray cluster (Version mismatch)")

    monkeypatch.setattr(session, "preflight", lambda *a, **k: None)  # the address's probe: it answers here
    monkeypatch.setattr(session.tuner, "connect_ray", cannot_join)
    with pytest.raises(ConfigError, match="cannot join the Ray cluster"):
        search("toy", tmp_path / "out", tmp_path / "cache", resources__address="10.0.0.5:6379")
    assert joined == ["10.0.0.5:6379"]
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()
