"""The package's layers (docs/architecture.md): what may import what, and what stays light.

- ``core`` imports nothing of the package outside ``core``; ``ros.names`` and ``ros.codec``
  (the wire format) only ``core`` and each other; ``bag`` and ``analysis`` nothing of the
  rclpy side; ``ros`` nothing of ``nodes``, ``tools`` or ``cli``; ``nodes`` nothing of
  ``tools`` or ``cli``. Checked on every import statement of every module (also those inside
  functions), from the source.
- Importing every module of ``core`` and ``ros.names`` / ``ros.codec`` in a fresh
  interpreter loads no rclpy, rosbags or matplotlib (``bag`` no rclpy either).
- No module is longer than :data:`MAX_LINES`.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / 'formation_control'
MAX_LINES = 450

#: Layer of a module (by dotted name prefix, most specific first) -> layers it may import.
WIRE = ('formation_control.ros.names', 'formation_control.ros.codec')
RULES: list[tuple[tuple[str, ...], tuple[str, ...]]] = [
    (('formation_control.core',), ('formation_control.core',)),
    (WIRE, ('formation_control.core', *WIRE)),
    (('formation_control.bag',), ('formation_control.core', 'formation_control.bag', *WIRE)),
    (('formation_control.analysis',), ('formation_control.core', 'formation_control.analysis')),
    (('formation_control.ros',), ('formation_control.core', 'formation_control.ros',
                                  'formation_control.bag')),
    (('formation_control.nodes',), ('formation_control.core', 'formation_control.ros',
                                    'formation_control.bag', 'formation_control.nodes')),
    (('formation_control.tools',), ('formation_control.core', 'formation_control.ros',
                                    'formation_control.bag', 'formation_control.nodes',
                                    'formation_control.analysis', 'formation_control.tools')),
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob('*.py')):
        parts = path.relative_to(ROOT).with_suffix('').parts
        name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
        out[name] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    """Package modules imported anywhere in a module (relative imports resolved).

    ``from formation_control.ros import codec`` imports the module ``ros.codec`` (the
    package's ``__init__`` is only a docstring); ``from ...ros.names import X`` the module.
    """
    modules = _modules()
    found = set()
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parent = package.rsplit('.', node.level - 1)[0] if node.level > 1 else package
                base = f'{parent}.{base}' if base else parent
            submodules = {f'{base}.{a.name}' for a in node.names} & set(modules)
            found.update(submodules or {base})
    return {m for m in found if m == 'formation_control' or m.startswith('formation_control.')}


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + '.') for p in prefixes)


def test_layers_import_only_downwards() -> None:
    modules = _modules()
    wrong = []
    for name, path in modules.items():
        rule = next((allowed for layer, allowed in RULES if _within(name, layer)), None)
        if rule is None:
            continue                      # cli, __main__, ros_layout, the package itself
        for imported in _imports(name, path):
            # `from formation_control.core import x` names the package and then the module
            if imported in ('formation_control',) or _within(imported, rule):
                continue
            wrong.append(f'{name} imports {imported}')
    assert not wrong, '\n'.join(wrong)


def test_the_rules_see_every_layer() -> None:
    """The rule table is not vacuous: each layer has modules, and a wrong import is found."""
    modules = _modules()
    for layer, _ in RULES:
        assert any(_within(name, layer) for name in modules), layer
    assert 'formation_control.ros.node' in _imports('formation_control.nodes.plant_node',
                                                    modules['formation_control.nodes.plant_node'])


def _loaded_after_import(modules: list[str]) -> dict[str, list[str]]:
    code = (
        'import importlib, json, sys\n'
        f'names = {modules!r}\n'
        'for name in names:\n'
        '    importlib.import_module(name)\n'
        'heavy = ("rclpy", "rosbags", "matplotlib")\n'
        'print(json.dumps({h: sorted(m for m in sys.modules if m == h or m.startswith(h + "."))'
        ' for h in heavy}))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_core_and_the_wire_format_import_without_ros_bags_or_plots() -> None:
    modules = [n for n in _modules() if _within(n, ('formation_control.core', *WIRE))]
    assert 'formation_control.core.inbox' in modules and WIRE[1] in modules
    loaded = _loaded_after_import(modules)
    assert loaded == {'rclpy': [], 'rosbags': [], 'matplotlib': []}, loaded


def test_bags_and_analysis_import_without_rclpy() -> None:
    modules = [n for n in _modules() if _within(n, ('formation_control.bag',
                                                    'formation_control.analysis'))]
    assert _loaded_after_import(modules)['rclpy'] == []


@pytest.mark.parametrize('name', sorted(_modules()))
def test_no_module_is_too_long(name: str) -> None:
    lines = len(_modules()[name].read_text().splitlines())
    assert lines <= MAX_LINES, f'{name}: {lines} lines'
