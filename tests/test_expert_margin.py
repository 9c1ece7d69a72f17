"""experiments.expert_margin's command line: task overrides typed by the configuration's declared
fields (tfdp_jax.presets.override), seeds in the shared grammar, and clear errors naming the flag."""

import pytest

from experiments import expert_margin


def test_overrides_are_typed_by_the_task_configuration_and_only_changes_are_kept():
    args = expert_margin.parse_args(["--task", "keyboard", "--set", "press_depth=0.02", "max_steps=200",
                                     "hover_dwell_steps=6", "--eval-seeds", "3"])
    assert args.overrides == {"press_depth": 0.02, "max_steps": 200}  # 6 is the default dwell
    assert isinstance(args.overrides["max_steps"], int)
    assert args.eval_seeds == [0, 1, 2]
    assert expert_margin.parse_args(["--task", "keyboard", "--eval-seeds", "4-5"]).eval_seeds == [4, 5]


@pytest.mark.parametrize("argv, message", [
    (["--set", "press_dept=0.02"], "KeyboardConfig has no field 'press_dept' (its fields: "),
    (["--set", "press_depth"], "must look like field=value with a field of KeyboardConfig ("),
    (["--set", "max_steps=long"], "max_steps must be an int, got 'long'"),
    (["--eval-seeds", "3-1"], "--eval-seeds: seed range '3-1'"),
    (["--seeds", "8"], "--eval-seeds"),
])
def test_bad_arguments_name_the_flag_and_what_was_expected(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        expert_margin.parse_args(["--task", "keyboard", *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
