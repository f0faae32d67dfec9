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
import os
import reprlib
import stat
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

#: Largest YAML file or text accepted [bytes]: a generated 1000-follower scenario is ~5.6 MB.
MAX_YAML_BYTES = 8 * 2**20
#: Deepest nesting of YAML collections accepted (a scenario needs 4).
MAX_YAML_DEPTH = 32
#: Longest string value accepted by :func:`string` [characters].
MAX_STRING_CHARS = 4096
#: Longest quote of a bad value in an error message [characters].
MAX_QUOTE_CHARS = 60

_BASE_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)   # libyaml when present


class _StrictLoader(_BASE_LOADER):  # type: ignore[misc]
    """The safe loader (libyaml if built in) that refuses a key given twice in a mapping."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    continue
                name = self.construct_object(key_node)
                if isinstance(name, list | dict) or name in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {short(name)}', key_node.start_mark)
                seen.add(name)
        return super().construct_mapping(node, deep)


def short(value: Any, limit: int = MAX_QUOTE_CHARS) -> str:
    """Return a bounded repr of ``value`` (at most about ``limit`` characters)."""
    if isinstance(value, str) and len(value) > limit:
        return repr(value[:limit]) + '...'
    quoter = reprlib.Repr()
    quoter.maxlevel, quoter.maxdict, quoter.maxlist, quoter.maxtuple = 2, 4, 6, 6
    quoter.maxstring = quoter.maxother = quoter.maxlong = limit
    text = quoter.repr(value)
    return text if len(text) <= limit + 10 else text[:limit] + '...'


def one_line(text: str, limit: int = 200) -> str:
    """Return ``text`` on one line, whitespace collapsed, cut to ``limit`` characters."""
    text = ' '.join(str(text).split())
    return text if len(text) <= limit else text[:limit] + '...'


def _line(event: Any) -> int | str:
    mark = event.start_mark
    return mark.line + 1 if mark is not None else '?'


def _check_events(text: str, key: str) -> None:
    """Refuse aliases and deep nesting from the event stream (no recursion, no expansion)."""
    depth = 0
    try:
        for event in yaml.parse(text, Loader=_BASE_LOADER):
            if isinstance(event, yaml.AliasEvent):
                raise ConfigError(key, f'YAML aliases are not accepted (*{short(event.anchor)}'
                                  f' at line {_line(event)}); write the value out')
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise ConfigError(key, f'YAML nested deeper than {MAX_YAML_DEPTH} levels '
                                      f'(line {_line(event)})')
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.YAMLError:
        return              # invalid YAML: the loader reports where


def parse_yaml(text: str, key: str) -> Any:
    """Parse YAML text with the package's limits; ConfigError naming ``key`` if refused.

    Refused: text over :data:`MAX_YAML_BYTES`, an alias (no expansion blow-up), nesting
    deeper than :data:`MAX_YAML_DEPTH`, a key given twice in one mapping, invalid YAML.
    """
    if not isinstance(text, str):
        raise ConfigError(key, f'expected YAML text, got {type(text).__name__}')
    if len(text) > MAX_YAML_BYTES:
        raise ConfigError(key, f'YAML text of {len(text)} characters, more than the '
                          f'{MAX_YAML_BYTES} accepted')
    _check_events(text, key)
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a safe loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        what = ' '.join(x for x in (exc.context, exc.problem) if x) or 'unreadable'
        raise ConfigError(key, f'not valid YAML: {one_line(what)}{where}') from None
    except yaml.YAMLError as exc:
        what = str(exc).replace('in "<unicode string>",', 'at')
        raise ConfigError(key, f'not valid YAML: {one_line(what)}') from None
    except (ValueError, RecursionError, MemoryError) as exc:   # e.g. an int of 10^5 digits
        raise ConfigError(key, f'not valid YAML: {one_line(str(exc))}') from None


def load_yaml_file(path: str | Path, key: str | None = None) -> Any:
    """Read and parse a YAML file (UTF-8, at most MAX_YAML_BYTES); errors name ``key``."""
    path = Path(path)
    key = str(path) if key is None else key
    try:
        with path.open('rb') as stream:
            if not stat.S_ISREG(os.fstat(stream.fileno()).st_mode):
                raise ConfigError(key, 'not a regular file')
            data = stream.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise ConfigError(key, f'cannot read: {exc.strerror}') from None
    if len(data) > MAX_YAML_BYTES:
        raise ConfigError(key, f'file larger than the {MAX_YAML_BYTES} bytes accepted')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise ConfigError(key, f'not UTF-8 text (byte 0x{data[exc.start]:02x} at offset '
                          f'{exc.start})') from None
    return parse_yaml(text, key)


# -- scalars ----------------------------------------------------------------------------------


def _kind(value: Any) -> str:
    return f'{type(value).__name__} {short(value)}'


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
        raise ConfigError(key, f'expected true or false, got {short(value)}')
    return value


def string(value: Any, key: str) -> str:
    """Check a string; return it."""
    if not isinstance(value, str):
        raise ConfigError(key, f'expected a string, got {_kind(value)}')
    if len(value) > MAX_STRING_CHARS:
        raise ConfigError(key, f'a string of {len(value)} characters, more than the '
                          f'{MAX_STRING_CHARS} accepted: {short(value)}')
    return value


def choice(value: Any, choices: Collection[str], key: str) -> str:
    """Check a string that is one of ``choices``; return it."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(key, f'must be one of {list(choices)}, got {short(value)}')
    return value


# -- collections ------------------------------------------------------------------------------


def int_list(value: Any, key: str) -> list[int]:
    """Check a list (or tuple) of integers; return it as a list."""
    if not isinstance(value, list | tuple) or not all(_is_integer(v) for v in value):
        raise ConfigError(key, f'expected a list of integers, got {short(value)}')
    return [int(v) for v in value]


def string_list(value: Any, key: str) -> list[str]:
    """Check a list (or tuple) of strings; return it as a list."""
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(key, f'expected a list of strings, got {short(value)}')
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
            name = name if isinstance(name, str) and len(name) <= MAX_QUOTE_CHARS else \
                short(name)
            raise ConfigError(f'{prefix}.{name}' if prefix else str(name),
                              f'unknown key; allowed keys are {allowed}')


def required_keys(data: Mapping[Any, Any], required: Iterable[str], prefix: str = '',
                  what: str = 'key') -> None:
    """Refuse ``data`` without one of the ``required`` keys (named ``prefix.key``)."""
    for name in required:
        if name not in data:
            raise ConfigError(f'{prefix}.{name}' if prefix else name, f'missing required {what}')
