"""Every declared parameter, any value: refused in one bounded sentence or taken, never a
traceback (in-process, the checks the node runs on its start-up values and on every set).

The values: wrong types (strings for numbers, numbers for strings, lists, bytes, None,
booleans), huge and tiny numbers, NaN and infinities, odd paths (a device, a FIFO-like
name, an unknown ``~user``, a NUL, 100,000 characters).  The real process starts with such
values are ``test_parameters.py::test_a_bad_start_up_value_ends_in_one_sentence``.
"""

from __future__ import annotations

import math

import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.errors import IRLDError, ParameterError
from irld_ros.node.settings import CONFIG_NAMES, SETTING_NAMES, NodeSettings
from irld_ros.ros.map_inputs import read_map_file
from irld_ros.ros.parameters import check_value, coerce

ODD_VALUES = [
    None, "", "abc", "1e400", "nan", "-inf", "0x10", "~nosuchuser_irld/x", "/dev/zero", "/dev/null", "/proc/self/mem", "/",
    "a\x00b", "é" * 3, "a" * 100_000, 0, -1, 1, 2**63, -(2**63), 10**30, -(10**30), 1e308, -1e308, 1e-320, -0.0, 1.5,
    math.nan, math.inf, -math.inf, True, False, [1, 2], [], ["a"], [1.5], [True], b"x", {"a": 1},
]  # fmt: skip
MAX_SENTENCE = 600


def build(name: str, value) -> None:
    """The settings object the node builds from an accepted value."""
    if name in CONFIG_NAMES:
        EstimatorConfig(**{name: value}).validate()
    else:
        NodeSettings().with_updates(**{name: value})


@pytest.mark.parametrize("name", CONFIG_NAMES + SETTING_NAMES)
def test_any_value_of_a_parameter_is_refused_in_one_bounded_sentence_or_taken(name):
    taken = []
    for value in ODD_VALUES:
        try:
            check_value(name, value)
        except ParameterError as exc:
            text = str(exc)
            assert "\n" not in text and len(text) <= MAX_SENTENCE and name in text, (name, repr(value)[:40], text[:200])
            continue
        build(name, coerce(name, value))  # a value that passes the check builds the node's settings
        taken.append(value)
    assert len(taken) < len(ODD_VALUES), f"{name} took every odd value"


@pytest.mark.parametrize("path", [p for p in ODD_VALUES if isinstance(p, str) and p])
def test_an_odd_map_file_is_one_sentence_or_a_map(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        settings = NodeSettings().with_updates(map_file=path)
    except IRLDError:
        return
    loaded, _, error = read_map_file(settings)
    assert loaded is None and error.startswith("map_file ") and "\n" not in error and len(error) <= MAX_SENTENCE, error[:300]
