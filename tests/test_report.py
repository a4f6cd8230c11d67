"""mil_tune.report: the search's plots."""

from __future__ import annotations

import warnings

from mil_tune.report import plot_mask_history


def test_long_modality_names_fit_the_mask_history_plot(tmp_path):
    """A 200-character modality name (the longest allowed) printed matplotlib's "Tight layout not applied"
    on the console at every search's end, and the plot was cut: its tick labels are shortened to fit."""
    names = ["m" + "x" * 199, "short"]
    history = [{"kept": "11", "loss": 0.1, "bits": [names[0]], "tried": [{"mask": "01", "loss": 0.2}]},
               {"kept": "01", "loss": 0.05, "bits": ["short"], "tried": []}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = plot_mask_history(history, names, tmp_path / "mask_history.png")
    assert path is not None and path.stat().st_size > 0
