from __future__ import annotations

import numpy as np
import pytest

from mil_tune.data import Kind, infer_kind
from mil_tune.errors import ConfigError
from mil_tune.masks import flip, mask_dict, mask_str, parse_mask

NAMES = ["proprio", "goal", "goal_copy"]


def test_parse_mask_forms():
    assert parse_mask("proprio=1, goal=0,goal_copy=1", NAMES) == (1, 0, 1)
    assert parse_mask({"proprio": 0, "goal": 0, "goal_copy": 0}, NAMES) == (0, 0, 0)  # all-zero is legal
    assert mask_str((1, 0, 1)) == "101"
    assert mask_dict((1, 0, 1), NAMES) == {"proprio": 1, "goal": 0, "goal_copy": 1}
    assert parse_mask("101", NAMES) == (1, 0, 1)  # a bit string in the modalities' order
    assert flip((1, 0, 1), 1, 1) == (1, 1, 1)


@pytest.mark.parametrize("spec, message", [
    ("proprio=1,goal=0", "does not name modality 'goal_copy'"),
    ("proprio=1,goal=0,goal_copy=1,wrist=0", "unknown modality 'wrist'"),
    ("proprio=1,goal=2,goal_copy=1", "not 0 or 1"),
    ("proprio", "is not NAME=0|1"),
    ("1012", "is not NAME=0|1"),
    ("1011", r"mask '1011' has 4 bits for 3 modalities \(proprio, goal, goal_copy\)"),  # was "not NAME=0\|1"
    ("1" * 5000, r"mask '1111.*1' \(5002 characters\) has 5000 bits for 3"),  # a line, not the 5000 bits
    ("proprio=1,goal=0,goal_copy=1,proprio=0", "names modality 'proprio' twice"),
    ({"proprio": True, "goal": 0, "goal_copy": 1}, "not 0 or 1"),
])
def test_bad_masks(spec, message):
    with pytest.raises(ConfigError, match=message):
        parse_mask(spec, NAMES)


def test_infer_kind():
    assert infer_kind((64, 64, 3), np.dtype(np.uint8)) is Kind.RGB
    assert infer_kind((64, 64, 1), np.dtype(np.float32)) is Kind.DEPTH
    assert infer_kind((7,), np.dtype(np.float32)) is Kind.LOW_DIM
    with pytest.raises(ConfigError, match="declare it under 'kinds:'"):
        infer_kind((2, 3, 4, 5), np.dtype(np.float32))
