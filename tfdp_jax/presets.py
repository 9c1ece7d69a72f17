"""The named presets, each ONE object pairing a policy configuration with a training one, and the
generic override of any of their fields (``experiments.train --set``).

    paper   the paper's networks and optimisation (``policy.config.PAPER``, ``training.config.PAPER``)
    gpu     the paper's networks with the recipe measured to learn the keyboard task on one GPU
    quick   sized to train in tens of minutes on a CPU
    smoke   tiny networks and a few dozen steps: every code path, none of the capacity

An override is ``part.field=value`` with part ``policy`` or ``train``, nested groups by more
dots (``policy.rendering.focus_floor=0.3``); the value is parsed by the field's declared type
(int, float, str, bool, None where the field allows it, tuples as comma-separated values) and the
configuration's own checks run on the result. ``override`` takes any frozen dataclass of
configuration fields this way (a task's configuration: ``press_depth=0.02``).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Sequence

from tfdp_jax.policy import config as policy_config
from tfdp_jax.training import config as train_config


@dataclasses.dataclass(frozen=True)
class Preset:
    """A policy configuration and the training configuration that goes with it."""

    policy: policy_config.PolicyConfig
    train: train_config.TrainConfig


PRESETS = {
    "paper": Preset(policy_config.PAPER, train_config.PAPER),
    "gpu": Preset(policy_config.GPU, train_config.GPU),
    "quick": Preset(policy_config.QUICK, train_config.QUICK),
    "smoke": Preset(policy_config.SMOKE, train_config.SMOKE),
}


def override(config, assignments: Sequence[str]):
    """``config`` (a frozen dataclass: a ``Preset``, or any configuration) with every
    ``'field=value'`` of ``assignments`` applied together, a field of a nested group named by dots
    (``'policy.n_action_steps=8'`` for a preset); all are checked as one change, so that
    ``policy.horizon=12 policy.n_action_steps=8`` passes, and a later assignment of the same field
    wins. A training length in steps (``train.num_steps``) replaces one in epochs, as
    ``--train-steps`` does.

    Raises:
      ValueError naming the assignment and what was expected: an unknown field (with the known
      ones), a value of the wrong type, a value the configuration's checks reject, or both
      ``num_steps`` and ``epochs`` of a training configuration.
    """
    changes: dict = {}
    for text in assignments:
        name, equals, value = text.partition("=")
        if not equals or not name.strip():
            raise ValueError(f"--set {text!r}: must look like {_form(config)}")
        _place(config, changes, name.strip().split("."), value.strip(), text)
    training = changes.get("train") if isinstance(config, Preset) else changes
    if isinstance(config, (Preset, train_config.TrainConfig)) and training and "num_steps" in training:
        if training.get("epochs") is not None:
            raise ValueError(f"--set {' '.join(assignments)}: give the training length as num_steps "
                             "or as epochs, not both")
        training["epochs"] = None
    return _apply(config, changes, " ".join(assignments))


def _form(config) -> str:
    """How an assignment to ``config`` is written, with an example."""
    if isinstance(config, Preset):
        return "part.field=value, e.g. policy.n_action_steps=8 or train.learning_rate=3e-4"
    fields = ", ".join(sorted(f.name for f in dataclasses.fields(config)))
    return f"field=value with a field of {type(config).__name__} ({fields})"


def _place(obj, changes: dict, path: list[str], value: str, text: str) -> None:
    """Checks ``path`` against the fields of ``obj`` and puts the parsed value into ``changes``."""
    fields = {f.name for f in dataclasses.fields(obj)}
    head = path[0]
    if head not in fields:
        raise ValueError(f"--set {text!r}: {type(obj).__name__} has no field {head!r} "
                         f"(its fields: {', '.join(sorted(fields))})")
    current = getattr(obj, head)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"--set {text!r}: {head} is a value, not a group of fields")
        _place(current, changes.setdefault(head, {}), path[1:], value, text)
    elif dataclasses.is_dataclass(current):
        raise ValueError(f"--set {text!r}: {head} is a group; set one of its fields "
                         f"({', '.join(f.name for f in dataclasses.fields(current))})")
    else:
        changes[head] = _parse(value, typing.get_type_hints(type(obj))[head], text, head)


def _apply(obj, changes: dict, texts: str):
    new = {name: _apply(getattr(obj, name), change, texts) if isinstance(change, dict) else change
           for name, change in changes.items()}
    try:
        return dataclasses.replace(obj, **new)
    except ValueError as error:
        raise ValueError(f"--set {texts}: {error}") from None


def _parse(value: str, hint, text: str, name: str):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        if value.lower() == "none" and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _parse(value, inner, text, name)
    if origin is tuple:
        return tuple(_parse(part.strip(), args[0], text, name) for part in value.split(",") if part.strip())
    if hint is bool:
        if value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ValueError(f"--set {text!r}: {name} must be true or false, got {value!r}")
    if hint in (int, float, str):
        try:
            return hint(value)
        except ValueError:
            raise ValueError(f"--set {text!r}: {name} must be {'an' if hint is int else 'a'} "
                             f"{hint.__name__}, got {value!r}") from None
    raise ValueError(f"--set {text!r}: {name} (of type {hint}) cannot be set from the command line")
