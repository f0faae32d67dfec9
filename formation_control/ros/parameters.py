"""Node parameters: declared from a spec, checked with :mod:`formation_control.core.config`.

A node lists its parameters as :class:`ParamSpec` values (name, default, description, the
checker of its value, read-only or not), declares them up front in its constructor
(:func:`declare`, a bad value is a ConfigError naming the parameter) and checks a change
in its on-set callback with :func:`check_changes` (the same checkers). Every parameter is
declared with ``dynamic_typing`` so that ``-p k1:=3`` (an integer) for a double is not a
type error; the checker decides (an integer is a number). A read-only parameter can be
given at start (command line, params file) but rclpy refuses to set it while the node runs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from typing import Any, NamedTuple

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.params import Scenario, load_scenario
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


def declare(node: Node, spec: ParamSpec) -> Any:
    """Declare a parameter on ``node`` and return its checked value (ConfigError if bad)."""
    descriptor = ParameterDescriptor(description=spec.description, dynamic_typing=True,
                                     read_only=spec.read_only)
    value = node.declare_parameter(spec.name, spec.default, descriptor).value
    return spec.check(value, spec.name)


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
