"""Node parameters: declared from a spec, typed, checked with :mod:`formation_control.core.config`.

A node lists its parameters as :class:`ParamSpec` values (name, default, description, the
checker of its value, read-only or not), declares them up front in its constructor
(:func:`declare`, a bad value is a ConfigError naming the parameter) and checks a change
in its on-set callback with :func:`check_changes` (the same checkers). Every parameter
that is not read-only must take effect while the node runs (a node's post-set callback).

Types: each parameter is declared statically typed, with the type of its default
(``ParameterDescriptor.type``), so that a value of another type is refused and never
retypes the parameter. An integer for a double is converted to the double, not refused:
at start (``-p k1:=3``, a params file's ``k1: 3``) by :func:`declare`, at run time
(``ros2 param set NODE k1 3``) by the pre-set callback :func:`integers_as_doubles`. A list
whose default is empty has no type to infer; it is declared dynamically typed and its
checker decides. A read-only parameter can be given at start (command line, params file)
but rclpy refuses to set it while the node runs.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any, NamedTuple

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.params import Gains, Scenario, load_scenario
from formation_control.ros.names import MODES, RELIABILITIES

Checker = Callable[[Any, str], Any]


def _any(value: Any, key: str) -> Any:
    return value


class ParamSpec(NamedTuple):
    """One node parameter: its name, default, description, checker and mutability."""

    name: str
    default: Any
    description: str
    check: Checker = _any
    read_only: bool = False


def choice_of(choices: Iterable[str]) -> Checker:
    """Return a checker accepting one of ``choices``."""
    options = tuple(choices)
    return lambda value, key: config.choice(value, options, key)


MODE = ParamSpec('mode', 'lockstep', 'lockstep | realtime', choice_of(MODES), read_only=True)
SCENARIO = ParamSpec('scenario', '', 'path of the scenario YAML file (required)',
                     config.string, read_only=True)


def estimate_reliability(description: str) -> ParamSpec:
    """Return the read-only ``estimate_reliability`` parameter (leader estimates' QoS)."""
    return ParamSpec('estimate_reliability', 'reliable', description,
                     choice_of(RELIABILITIES), read_only=True)


def parameter_type(default: Any) -> Parameter.Type | None:
    """Return the static type of a parameter with this default (None: an empty list, untyped)."""
    if isinstance(default, list | tuple):
        return Parameter.Type.from_parameter_value(list(default)) if default else None
    return Parameter.Type.from_parameter_value(default)


#: How a type is named in a refusal.
TYPE_NAMES = {
    Parameter.Type.BOOL: 'true or false', Parameter.Type.INTEGER: 'an integer',
    Parameter.Type.DOUBLE: 'a number', Parameter.Type.STRING: 'a string',
    Parameter.Type.INTEGER_ARRAY: 'a list of integers',
    Parameter.Type.DOUBLE_ARRAY: 'a list of numbers',
    Parameter.Type.STRING_ARRAY: 'a list of strings',
    Parameter.Type.BOOL_ARRAY: 'a list of booleans',
}


def typed_value(value: Any, kind: Parameter.Type | None, key: str) -> Any:
    """Return ``value`` in the parameter type ``kind``: an integer becomes a double.

    Raises ConfigError naming ``key`` for a value of another type (``kind`` None: any).
    """
    if kind is None:
        return value
    if kind == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == Parameter.Type.DOUBLE_ARRAY and isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    try:
        given = Parameter.Type.from_parameter_value(value)
    except TypeError:
        given = None
    if given != kind:
        raise ConfigError(key, f'expected {TYPE_NAMES.get(kind, kind.name)}, got '
                          f'{type(value).__name__} {value!r}')
    return value


def declare(node: Node, spec: ParamSpec) -> Any:
    """Declare a parameter on ``node`` and return its checked value (ConfigError if bad)."""
    kind = parameter_type(spec.default)
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only,
                                     dynamic_typing=kind is None)
    overrides = getattr(node, '_parameter_overrides', {})
    given = overrides.get(spec.name)
    if given is not None and given.type_ != Parameter.Type.NOT_SET:
        value = typed_value(given.value, kind, spec.name)
        if value is not given.value:
            overrides[spec.name] = Parameter(spec.name, value=value)
    try:
        value = node.declare_parameter(spec.name, spec.default, descriptor).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise ConfigError(spec.name, str(exc)) from None
    return spec.check(value, spec.name)


def integers_as_doubles(node: Node) -> Callable[[list[Parameter]], list[Parameter]]:
    """Return a pre-set callback that turns an integer for a double parameter into a double.

    ``ros2 param set NODE k1 3`` sends an integer; without this a statically typed double
    refuses it ("Wrong parameter type").
    """
    def convert(params: list[Parameter]) -> list[Parameter]:
        out = []
        for param in params:
            if param.type_ == Parameter.Type.INTEGER and node.has_parameter(param.name) and \
                    node.describe_parameter(param.name).type == Parameter.Type.DOUBLE.value:
                param = Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
            out.append(param)
        return out
    return convert


def check_changes(specs: Mapping[str, ParamSpec], params: Iterable[Parameter]
                  ) -> dict[str, Any]:
    """Check the new values of parameters being set; return the known ones, checked.

    Parameters not in ``specs`` are left to whoever declared them (rclpy's own, e.g.
    ``use_sim_time``). Raises the ConfigError of the first bad value.
    """
    return {p.name: specs[p.name].check(p.value, p.name) for p in params if p.name in specs}


def verdict(check: Callable[[], object]) -> SetParametersResult:
    """Run a parameter check; a ConfigError becomes a refusal with its text as reason."""
    try:
        check()
    except ConfigError as exc:
        return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)


_scenario_cache: dict[tuple[str, int], Scenario] = {}


def load_scenario_cached(path: str) -> Scenario:
    """Load and validate a scenario once per file version and process.

    With ``--single-process`` every node of a large team loads the same file, and its
    validation (eigenvalues of the graph) is O(N^3). A Scenario is immutable.
    """
    if not path:
        raise ConfigError('scenario', 'required parameter missing: the path of the '
                          'scenario YAML (--ros-args -p scenario:=FILE)')
    resolved = os.path.realpath(path)
    try:
        key = (resolved, os.stat(resolved).st_mtime_ns)
    except OSError:
        return load_scenario(path)      # raises the ConfigError naming the file
    if key not in _scenario_cache:
        _scenario_cache[key] = load_scenario(resolved)
    return _scenario_cache[key]


def gain_spec(key: str, default: float) -> ParamSpec:
    """Return the parameter of gain ``gains.<section>.<name>`` (settable while running)."""
    section, name = key.split('.')[1:]
    return ParamSpec(key, default, f'{section} gain {name} (default: the scenario\'s; may be '
                     'set while running, checked as the scenario is)', config.number)


def gains_usage() -> str:
    """List the gain parameters ``gains.<section>.<name>`` of a follower (``--help``)."""
    lines = ['Gains (numbers, may be set while running: a new value is checked as the scenario '
             'is, refused with the reason, else used from the next step; default: the '
             'scenario\'s):']
    for section, kind in typing.get_type_hints(Gains).items():
        lines.append('  ' + ', '.join(f'gains.{section}.{f.name}'
                                      for f in dataclasses.fields(kind)))
    return '\n'.join(lines)


# -- --help -----------------------------------------------------------------------------------

#: Options of a node executable that print its usage (before ``--ros-args``).
HELP_OPTIONS = ('-h', '--help')


def wants_help(argv: list[str]) -> bool:
    """Whether a node's command line (without the program name) asks for its usage."""
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    return any(arg in HELP_OPTIONS for arg in own)


def _default_text(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list | tuple):
        return '[' + ', '.join(_default_text(v) for v in value) + ']'
    return str(value).lower() if isinstance(value, bool) else str(value)


def usage(executable: str, node_name: str, doc: str | None, specs: Iterable[ParamSpec],
          notes: str = '') -> str:
    """Return the usage of a node executable: how to start it and every parameter.

    ``doc``: the node module's docstring; its first paragraph is the summary.
    """
    summary = (doc or '').strip().split('\n\n')[0]
    lines = [f'usage: ros2 run formation_control {executable} [--ros-args -p NAME:=VALUE ... '
             '| --params-file FILE]',
             f'       {executable} --help',
             '', summary, '',
             f'Node {node_name!r}. Parameters (ro: read-only, fixed at start; others may be '
             'set while running):']
    for spec in specs:
        kind = parameter_type(spec.default)
        type_name = TYPE_NAMES.get(kind, 'any') if kind is not None else 'a list'
        flag = 'ro' if spec.read_only else 'rw'
        lines.append(f'  {spec.name} ({type_name}, {flag}, default {_default_text(spec.default)})')
        lines.append(f'      {spec.description}')
    if notes:
        lines += ['', notes.strip()]
    lines += ['', 'Write a params file for a scenario with: formation-control params --config '
              'SCENARIO --out FILE']
    return '\n'.join(lines) + '\n'
