"""Configuration input: the one YAML loader and the one set of value checkers.

Every value the package takes from a user or from outside (a scenario file, a fault file,
a ROS node parameter, a command-line option, a scenario received over DDS) is checked by
the functions here, and a bad one raises one :class:`ConfigError` that names the key and
the reason. Every YAML file is read by :func:`load_yaml_file` and every YAML text by
:func:`parse_yaml`, so that the parser's limits live in one place.

The checkers take ``(value, key, ...)`` and return the value in its Python type; none of
them converts between types (an integer is a number, a boolean is not).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A configuration that cannot be used; ``key`` names the offending entry."""

    def __init__(self, key: str, reason: str) -> None:
        """Record the offending key and why it is refused."""
        super().__init__(f'{key}: {reason}')
        self.key = key
        self.reason = reason


# -- YAML -----------------------------------------------------------------------------------


def parse_yaml(text: str, key: str) -> Any:
    """Parse YAML text (safe loader); ConfigError ``key: not valid YAML`` if it is not."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(key, f'not valid YAML: {exc}') from None


def load_yaml_file(path: str | Path, key: str | None = None) -> Any:
    """Read and parse a YAML file; errors name ``key`` (default: the path)."""
    path = Path(path)
    key = str(path) if key is None else key
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(key, f'cannot read: {exc.strerror}') from None
    return parse_yaml(text, key)


# -- scalars ----------------------------------------------------------------------------------


def _kind(value: Any) -> str:
    return f'{type(value).__name__} {value!r}'


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def number(value: Any, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """Check a finite number (int or float, not bool) in ``[lo, hi]``; return it as float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, f'expected a number, got {_kind(value)}')
    if not math.isfinite(value):
        raise ConfigError(key, f'must be finite, got {value!r}')
    if not lo <= value <= hi:
        if math.isfinite(lo) and math.isfinite(hi):
            bound = f'in [{lo}, {hi}]'
        else:
            bound = f'>= {lo}' if math.isfinite(lo) else f'<= {hi}'
        raise ConfigError(key, f'must be {bound}, got {value!r}')
    return float(value)


def positive(value: Any, key: str) -> float:
    """Check a finite number > 0; return it as float."""
    value = number(value, key)
    if not value > 0:
        raise ConfigError(key, f'must be positive, got {value!r}')
    return value


def non_negative(value: Any, key: str) -> float:
    """Check a finite number >= 0; return it as float."""
    value = number(value, key)
    if value < 0:
        raise ConfigError(key, f'must be non-negative, got {value!r}')
    return value


def integer(value: Any, key: str, minimum: int | None = None, maximum: int | None = None
            ) -> int:
    """Check an integer (not bool) in ``[minimum, maximum]``; return it."""
    if not _is_integer(value):
        raise ConfigError(key, f'expected an integer, got {_kind(value)}')
    if minimum is not None and maximum is not None and not minimum <= value <= maximum:
        raise ConfigError(key, f'must be in {minimum}..{maximum}, got {value}')
    if minimum is not None and value < minimum:
        raise ConfigError(key, f'must be >= {minimum}, got {value}')
    if maximum is not None and value > maximum:
        raise ConfigError(key, f'must be <= {maximum}, got {value}')
    return int(value)


def boolean(value: Any, key: str) -> bool:
    """Check true or false; return it."""
    if not isinstance(value, bool):
        raise ConfigError(key, f'expected true or false, got {value!r}')
    return value


def string(value: Any, key: str) -> str:
    """Check a string; return it."""
    if not isinstance(value, str):
        raise ConfigError(key, f'expected a string, got {_kind(value)}')
    return value


def choice(value: Any, choices: Collection[str], key: str) -> str:
    """Check a string that is one of ``choices``; return it."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(key, f'must be one of {list(choices)}, got {value!r}')
    return value


# -- collections ------------------------------------------------------------------------------


def int_list(value: Any, key: str) -> list[int]:
    """Check a list (or tuple) of integers; return it as a list."""
    if not isinstance(value, list | tuple) or not all(_is_integer(v) for v in value):
        raise ConfigError(key, f'expected a list of integers, got {value!r}')
    return [int(v) for v in value]


def string_list(value: Any, key: str) -> list[str]:
    """Check a list (or tuple) of strings; return it as a list."""
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(key, f'expected a list of strings, got {value!r}')
    return list(value)


def mapping(value: Any, key: str, what: str = 'a mapping') -> dict[Any, Any]:
    """Check a mapping (a YAML dict); ``what`` says what was expected."""
    if not isinstance(value, dict):
        raise ConfigError(key, f'expected {what}, got {_kind(value)}')
    return value


def known_keys(data: Mapping[Any, Any], allowed: Iterable[str], prefix: str = '') -> None:
    """Refuse a key of ``data`` that is not in ``allowed`` (named ``prefix.key``)."""
    allowed = sorted(allowed)
    for name in data:
        if name not in allowed:
            raise ConfigError(f'{prefix}.{name}' if prefix else str(name),
                              f'unknown key; allowed keys are {allowed}')


def required_keys(data: Mapping[Any, Any], required: Iterable[str], prefix: str = '',
                  what: str = 'key') -> None:
    """Refuse ``data`` without one of the ``required`` keys (named ``prefix.key``)."""
    for name in required:
        if name not in data:
            raise ConfigError(f'{prefix}.{name}' if prefix else name, f'missing required {what}')
