"""The grammar the experiment CLIs share.

    --train-steps N     optimiser steps (train, replicate)
    --sample-steps N    sampling steps of the evaluation's sampler (train, evaluate, open_loop)
    --eval-seeds S      the closed-loop trials (train, evaluate, replicate), in the form of
                        ``parse_seeds``: '24' is the 24 seeds 0-23, '0-23' the same, '1,5,7' and
                        '0-3,8' lists; one seed s is 's-s'
    --seed N            the training seed (train, replicate)

Flags of earlier versions fail with a message naming their replacement (``renamed``) rather
than being accepted under two names.
"""

from __future__ import annotations

import argparse


def parse_seeds(text: str) -> list[int]:
    """'24' -> [0, ..., 23] (a count); '0-23' -> the same; '1,5,7' -> [1, 5, 7];
    '0-3,8' -> [0, 1, 2, 3, 8]; '5-5' -> [5].

    Raises:
      ValueError naming the text and the expected forms.
    """
    form = "a count '24' (seeds 0-23), a range '0-23' or a list '1,5,7' / '0-3,8'"
    text = str(text).strip()
    if text.isdigit():
        if int(text) < 1:
            raise ValueError(f"seeds must be {form}; a count must be >= 1, got {text!r}")
        return list(range(int(text)))
    seeds = []
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        try:
            seeds.extend(range(int(low), int(high) + 1) if dash else [int(part)])
        except ValueError:
            raise ValueError(f"seeds must be {form}, got {text!r}") from None
        if dash and int(high) < int(low):
            raise ValueError(f"seed range {part!r} of {text!r} is empty (high < low)")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must not repeat, got {text!r}")
    return seeds


class _Renamed(argparse.Action):
    def __init__(self, option_strings, dest, replacement: str = "", **kwargs):
        self.replacement = replacement
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} was renamed: use {self.replacement}")


def renamed(parser: argparse.ArgumentParser, **replacements: str) -> None:
    """Old flags (``steps='--train-steps'`` for ``--steps``) that fail naming the new one."""
    for old, new in replacements.items():
        parser.add_argument("--" + old.replace("_", "-"), dest=f"_renamed_{old}", action=_Renamed,
                            replacement=new)


def comma_list(flag: str, text: str, known) -> list[str]:
    """'keyboard,drawers' -> ['keyboard', 'drawers'], each one of ``known``.

    Raises:
      ValueError naming ``flag``, each unknown name (or an empty list) and the known ones.
    """
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in known]
    if unknown or not names:
        raise ValueError(f"{flag}: unknown {', '.join(map(repr, unknown)) or 'empty list'}; "
                         f"choose from {', '.join(known)}")
    return names


def by_preset(presets: dict, value) -> str:
    """'gpu 200 epochs, paper 150 epochs, quick 3000 steps': a field's default in each preset,
    for help strings."""
    return ", ".join(f"{name} {value(preset)}" for name, preset in sorted(presets.items()))


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends '(default: X)' only where the help does not say the default itself and X is
    not None (a None default means 'the preset's' or 'the run's', which the help spells out)."""

    def _get_help_string(self, action):
        if action.default is None or "default:" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def tilt_degrees(text: str) -> float:
    """The --global-camera-tilt type: degrees in [0, ``tfdp_jax.sim.robot.scene.MAX_GLOBAL_TILT_DEG``],
    so that a tilt out of range is a usage error before anything runs."""
    from tfdp_jax.sim.robot.scene import MAX_GLOBAL_TILT_DEG

    tilt = float(text)
    if not 0 <= tilt <= MAX_GLOBAL_TILT_DEG:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_GLOBAL_TILT_DEG:g}] degrees, got {tilt:g}")
    return tilt


def add_global_camera_tilt(group) -> None:
    """The --global-camera-tilt flag of the commands that collect demonstrations."""
    from tfdp_jax.sim.robot.scene import MAX_GLOBAL_TILT_DEG

    group.add_argument("--global-camera-tilt", type=tilt_degrees, default=0.0, metavar="DEG",
                       help="collect with the global camera tilted DEG degrees from straight down, "
                            f"towards the far side of the table (0 to {MAX_GLOBAL_TILT_DEG:g}); runs "
                            "trained on those demonstrations are evaluated with the same camera")
