"""Property test: every invalid mutation of config/paper.yaml is refused naming its key."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_control.core.params import (
    LEADER_OPTIONAL,
    OPTIONAL,
    ConfigError,
    scenario_from_dict,
)

PAPER = yaml.safe_load((Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml')
                       .read_text())


def leaves(node, prefix=''):
    """Yield (path, value) of every scalar or list-of-numbers leaf; lists index as [i]."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, f'{prefix}.{k}' if prefix else k)
    elif isinstance(node, list) and node and isinstance(node[0], dict | list) and \
            not all(isinstance(x, int | float) for x in node):
        for i, v in enumerate(node):
            yield from leaves(v, f'{prefix}[{i}]')
    else:
        yield prefix, node


def parts(path):
    return [int(p) if p.isdigit() else p for p in path.replace('[', '.').replace(']', '')
            .split('.')]


def parent_and_key(data, path):
    node = data
    ps = parts(path)
    for p in ps[:-1]:
        node = node[p]
    return node, ps[-1]


LEAVES = [(p, v) for p, v in leaves(PAPER) if not p.startswith('graph')]
NUMERIC = [(p, v) for p, v in LEAVES if isinstance(v, int | float) and not isinstance(v, bool)]
POSITIVE_SECTIONS = ('gains.', 'robot.', 'scenario.duration', 'scenario.control_period')
OPTIONAL_NAMES = set().union(*OPTIONAL.values()) | LEADER_OPTIONAL


def expect_refused(data, key_prefix):
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    err = info.value
    assert err.key.startswith(key_prefix), f'{err} (mutated {key_prefix})'
    assert err.reason and '\n' not in str(err)
    return err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(LEAVES))
def test_wrong_type_names_the_key(leaf):
    path, value = leaf
    data = copy.deepcopy(PAPER)
    node, key = parent_and_key(data, path)
    node[key] = ['not', 'this'] if isinstance(value, str) else 'not a number'
    expect_refused(data, path)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(NUMERIC), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_names_the_key(leaf, bad):
    path, _ = leaf
    data = copy.deepcopy(PAPER)
    node, key = parent_and_key(data, path)
    node[key] = bad
    err = expect_refused(data, path)
    assert 'finite' in err.reason or 'integer' in err.reason


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([leaf for leaf in NUMERIC if leaf[0].startswith(POSITIVE_SECTIONS)]),
       st.floats(min_value=-1e3, max_value=-1e-6))
def test_negative_gain_or_parameter_names_the_key(leaf, negative):
    path, _ = leaf
    data = copy.deepcopy(PAPER)
    node, key = parent_and_key(data, path)
    node[key] = negative
    expect_refused(data, path)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([leaf for leaf in LEAVES if parts(leaf[0])[-1] not in OPTIONAL_NAMES
                        and not isinstance(parts(leaf[0])[-1], int)]))
def test_missing_required_key_names_it(leaf):
    path, _ = leaf
    data = copy.deepcopy(PAPER)
    node, key = parent_and_key(data, path)
    del node[key]
    err = expect_refused(data, path)
    assert 'missing' in err.reason


MAPPINGS = sorted({p.rsplit('.', 1)[0] for p, _ in LEAVES if '.' in p})


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(MAPPINGS), st.text('abcdefghijklmnopqrstuvwxyz_', min_size=3,
                                           max_size=12))
def test_unknown_key_names_it(mapping, name):
    data = copy.deepcopy(PAPER)
    node, key = parent_and_key(data, mapping + '.x')
    if name in node:
        return
    node[name] = 1.0
    expect_refused(data, f'{mapping}.{name}')


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2), st.integers(0, 2), st.sampled_from(['self', 'asym', 'negative']))
def test_bad_adjacency_names_the_entry(i, j, kind):
    data = copy.deepcopy(PAPER)
    a = data['graph']['adjacency']
    if kind == 'self':
        a[i][i] = 1
        key = f'graph.adjacency[{i}][{i}]'
    elif i == j:
        return
    elif kind == 'asym':
        a[i][j] = 0.5
        key = f'graph.adjacency[{min(i, j)}][{max(i, j)}]'
    else:
        a[i][j] = a[j][i] = -1
        key = f'graph.adjacency[{min(i, j)}][{max(i, j)}]'
    expect_refused(data, key)


def test_disconnected_graph_and_duplicate_ids():
    data = copy.deepcopy(PAPER)
    data['graph']['adjacency'] = [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    assert 'not connected' in expect_refused(data, 'graph.adjacency').reason
    data = copy.deepcopy(PAPER)
    data['followers'][2]['id'] = 2
    assert 'duplicate' in expect_refused(data, 'followers[2].id').reason
