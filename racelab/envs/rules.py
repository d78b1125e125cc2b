"""The rules an env's arguments are checked by: one `Rule` per argument (what is allowed, in words, and a
function returning the value's normal form), built from the few kinds below, and `convert_arguments`,
which checks a whole set of them and names the argument, its value and what is allowed when one is
not. `RaceEnv`'s arguments (`racelab.envs.env.ARGUMENTS`), the track generator's
(`racelab.envs.generated_tracks.ARGUMENTS`) and the setups' own (`racelab.envs.setups.SETUP_ARGUMENTS`)
are all tables of these rules.
"""
from __future__ import annotations

import math
import numbers
from typing import Callable, NamedTuple

import numpy as np


class Rule(NamedTuple):
    allowed: str  # the allowed values, in words, for the error message
    convert: Callable  # value -> its normal form; raises TypeError or ValueError when not allowed


def real(low=-math.inf, high=math.inf, low_open=False, high_open=False) -> Rule:
    def convert(value):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError
        value = float(value)
        above = value > low if low_open else value >= low
        below = value < high if high_open else value <= high
        if not (math.isfinite(value) and above and below):
            raise ValueError
        return value
    span = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open or high == math.inf else ']'}"
    return Rule(f"a finite real number in {span}", convert)


def integer(low: int, high: int | None = None) -> Rule:
    def convert(value):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError
        if not (low <= value and (high is None or value <= high)):
            raise ValueError
        return int(value)
    return Rule(f"an integer in [{low}, {'inf)' if high is None else f'{high}]'}", convert)


def choice(*options) -> Rule:
    def convert(value):
        if not isinstance(value, str) or value not in options:
            raise ValueError
        return str(value)
    return Rule(f"one of {', '.join(map(repr, options))}", convert)


def flag() -> Rule:
    def convert(value):
        if not isinstance(value, (bool, np.bool_)):
            raise TypeError
        return bool(value)
    return Rule("True or False", convert)


def pair(rule: Rule, what: str, ordered: bool = False) -> Rule:
    def convert(value):
        if isinstance(value, (str, bytes)) or len(value) != 2:
            raise ValueError
        pair = tuple(rule.convert(v) for v in value)
        if ordered and not pair[0] <= pair[1]:
            raise ValueError
        return pair
    return Rule(f"a pair {what}, each {rule.allowed}", convert)


def names(known, what: str, allow_empty: bool) -> Rule:
    def convert(value):
        if isinstance(value, (str, bytes)):
            raise TypeError
        chosen = tuple(value)
        if any(n not in known for n in chosen) or len(set(chosen)) != len(chosen) or not (chosen or allow_empty):
            raise ValueError
        return chosen
    empty = "" if allow_empty else "non-empty "
    return Rule(f"a {empty}tuple of distinct {what}; known {what}: {', '.join(known)}", convert)


def value_or_range(rule: Rule) -> Rule:
    """A value, or a (low, high) range of such values drawn at every reset (`real_car.episode_value`)."""
    ranged = pair(rule, "(low, high) with low <= high", ordered=True)

    def convert(value):
        return rule.convert(value) if isinstance(value, numbers.Real) else ranged.convert(value)
    return Rule(f"{rule.allowed}, or {ranged.allowed}", convert)


def optional(rule: Rule) -> Rule:
    return Rule(f"None or {rule.allowed}", lambda v: None if v is None else rule.convert(v))


def mapping() -> Rule:
    def convert(value):
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise TypeError
        return dict(value)
    return Rule("None or a dict", convert)


def convert(owner: str, name: str, rule: Rule, value):
    """``value``'s normal form by ``rule``, or ValueError naming whose argument it is (``owner``), the
    argument, its value and what is allowed."""
    try:
        return rule.convert(value)
    except (TypeError, ValueError) as exc:
        detail = f" ({exc})" if str(exc) else ""
        raise ValueError(f"{owner} argument {name}={value!r} is not allowed{detail}: {name} must be "
                         f"{rule.allowed}") from None


def convert_arguments(owner: str, rules: dict[str, Rule], defaults: dict, kwargs: dict) -> dict:
    """Every argument of `rules` (from `kwargs`, else `defaults`) in its normal form (`convert`), or
    ValueError naming the unknown ones; `owner` names whose arguments they are.
    `racelab.envs.env.validate_env_kwargs` and `racelab.envs.generated_tracks` use it."""
    unknown = sorted(set(kwargs) - set(rules))
    if unknown:
        raise ValueError(f"unknown {owner} argument(s) {unknown}; known: {', '.join(rules)}")
    return {name: convert(owner, name, rule, kwargs.get(name, defaults[name])) for name, rule in rules.items()}
