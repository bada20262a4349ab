"""Checks of configuration values: each rule and its message written once, for every layer.

Two ways in:

* the ``check_*`` functions test one value and raise the exception class given (``ValueError`` for a
  config object, :class:`interfaces.errors.UsageError` for a flag, a file's own error for a file),
  naming the value as the caller does (``"--fc-impl"``, ``"budget.toml: [cost_box] points"``);
* the field makers :func:`one_of`, :func:`positive`, :func:`nonnegative` and :func:`fraction` give a
  dataclass field its default and its rule together, and a dataclass derived from
  :class:`CheckedFields` runs every field's rule at construction (:func:`check_fields`), so that no
  list of field names repeats the class's own and no rule is left unchecked.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar, cast

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T")

Rule = Callable[[str, Any], None]
"""A field's rule: called with the value's name and the value, raises ``ValueError`` when it is out of range."""

_RULE_KEY = "config_check"
"""Key of a field's rule in its ``dataclasses.field`` metadata."""


def choice_text(choices: Sequence[object]) -> str:
    """The choices as a message lists them: ``'a'``, ``'a' or 'b'``, ``'a', 'b' or 'c'``."""
    names = [repr(c) for c in choices]
    return " or ".join(names) if len(names) <= 2 else f"{', '.join(names[:-1])} or {names[-1]}"


def check_choice(name: str, value: object, choices: Sequence[object], error: type[Exception] = ValueError) -> None:
    """Raise ``error`` unless ``value`` is one of ``choices`` ("<name> must be 'a' or 'b', got ...")."""
    if value not in choices:
        raise error(f"{name} must be {choice_text(choices)}, got {value!r}")


def check_positive(name: str, value: float, error: type[Exception] = ValueError) -> None:
    """Raise ``error`` unless ``value`` is finite and > 0."""
    if not (math.isfinite(value) and value > 0):
        raise error(f"{name} must be a positive finite number, got {value!r}")


def check_nonnegative(name: str, value: float, error: type[Exception] = ValueError) -> None:
    """Raise ``error`` unless ``value`` is finite and >= 0."""
    if not (math.isfinite(value) and value >= 0):
        raise error(f"{name} must be finite and >= 0, got {value!r}")


def check_fraction(name: str, value: float, error: type[Exception] = ValueError) -> None:
    """Raise ``error`` unless ``value`` is in (0, 1] (a share: of a headroom, of a budget)."""
    if not 0 < value <= 1:
        raise error(f"{name} must be in (0, 1], got {value!r}")


def _checked_field(default: T, rule: Rule) -> T:
    """A dataclass field: its default, and its rule in the metadata :func:`check_fields` reads."""
    return dataclasses.field(default=default, metadata={_RULE_KEY: rule})


def one_of(choices: tuple[T, ...], default: T) -> T:
    """A dataclass field with ``default`` that must be one of ``choices`` (:func:`check_choice`)."""
    return _checked_field(default, functools.partial(check_choice, choices=choices))


def positive(default: float) -> float:
    """A dataclass field with ``default`` that must be finite and > 0 (:func:`check_positive`)."""
    return _checked_field(default, check_positive)


def nonnegative(default: float) -> float:
    """A dataclass field with ``default`` that must be finite and >= 0 (:func:`check_nonnegative`)."""
    return _checked_field(default, check_nonnegative)


def fraction(default: float) -> float:
    """A dataclass field with ``default`` that must be in (0, 1] (:func:`check_fraction`)."""
    return _checked_field(default, check_fraction)


def check_fields(config: DataclassInstance, label: str) -> None:
    """Run the rule of every field made by :func:`one_of`, :func:`positive`, ... (:class:`CheckedFields`).

    Parameters
    ----------
    config : dataclass instance
        The object built; its fields are checked in their order, the first one out of range raises.
    label : str
        What the message calls the object (``"prefilter"``: "prefilter zeta must be ...").

    Raises
    ------
    ValueError
        A field's value breaks its rule.
    """
    for f in dataclasses.fields(config):
        rule = f.metadata.get(_RULE_KEY)
        if rule is not None:
            rule(f"{label} {f.name}", getattr(config, f.name))


class CheckedFields:
    """Base of a dataclass whose fields carry their rules: :func:`check_fields` runs them all at construction.

    The class names itself for the messages with a class keyword,
    ``class PrefilterConfig(CheckedFields, label="prefilter")`` ("prefilter zeta must be ..."; the
    class's name without one). A subclass with a ``__post_init__`` of its own calls
    ``super().__post_init__()`` in it.
    """

    _check_label: ClassVar[str] = ""

    def __init_subclass__(cls, *, label: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._check_label = label or cls.__name__

    def __post_init__(self) -> None:
        check_fields(cast("DataclassInstance", self), self._check_label)
