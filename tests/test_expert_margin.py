"""experiments.expert_margin's configuration overrides are typed by the task's defaults and
reject unknown fields and unparsable values with the flag's text."""

import pytest

from experiments import expert_margin
from tfdp_jax.sim.tasks.keyboard import KeyboardConfig


def test_overrides_take_the_type_of_the_fields_default():
    overrides = expert_margin.parse_overrides(["press_depth=0.02", "max_steps=200"], KeyboardConfig)
    assert overrides == {"press_depth": 0.02, "max_steps": 200}
    assert isinstance(overrides["max_steps"], int)


@pytest.mark.parametrize("item, message", [
    ("press_dept=0.02", "NAME one of"),
    ("press_depth", "expected NAME=VALUE"),
    ("max_steps=long", "max_steps must be of type int, got 'long'"),
])
def test_bad_overrides_name_the_flag_and_what_was_expected(item, message):
    with pytest.raises(SystemExit, match=message):
        expert_margin.parse_overrides([item], KeyboardConfig)
