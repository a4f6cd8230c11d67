"""mil_tune.fields: values read back from JSON or YAML."""

import pytest

from mil_tune.fields import is_json


@pytest.mark.parametrize(("value", "kind", "expected"), [
    (3, int, True), (True, int, False), (3.0, int, False), ("3", int, False),
    (3, float, True), (2.5, float, True), (False, float, False), (None, float, False),
    (True, bool, True), (1, bool, False), ("a", str, True), (True, str, False),
])
def test_a_boolean_is_no_number_and_an_integer_is_a_float(value, kind, expected):
    """Python's bool is an int, so a bare isinstance took JSON's `true` for a trial index or an attempt."""
    assert is_json(value, kind) is expected
