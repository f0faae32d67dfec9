"""package.xml declares every runtime dependency of the package (issue 12, item 5).

The third-party imports of every module under formation_control/ (read with ``ast``, nothing
is imported; imports inside functions count too: they run when the command does) are mapped
to their rosdep keys and must be ``exec_depend`` (or ``depend``) of package.xml, so that a
rosdep-driven install (``rosdep install --from-paths src``) can start every node and command.
A key whose rosdep rule installs with pip (``*-pip``) must also be explained by a comment in
package.xml naming ``pip install <name>``: rosdep then needs pip on the machine. Conversely
every ``exec_depend`` must still be imported somewhere.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'formation_control'

#: Top-level import name -> rosdep key (ROS packages are their own key).
ROSDEP_KEYS = {
    **{name: name for name in (
        'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'ament_index_python', 'std_msgs',
        'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'rosgraph_msgs', 'diagnostic_msgs',
        'visualization_msgs')},
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    # rosdistro rosdep/python.yaml: apt on Debian and Ubuntu (the package treats it optional)
    'numba': 'python3-numba',
    # rosdistro rosdep/python.yaml: a pip rule (no apt package)
    'rosbags': 'python3-rosbags-pip',
}
#: rosdep keys installed with pip -> the name ``pip install`` takes.
PIP_KEYS = {'python3-rosbags-pip': 'rosbags'}


def third_party_imports(package_dir: Path) -> dict[str, set[str]]:
    """Return each third-party top-level module imported under ``package_dir`` -> files.

    Absolute imports anywhere in a module (also inside functions and ``try``); relative
    imports, the standard library and the package itself are left out.
    """
    found: dict[str, set[str]] = defaultdict(set)
    first_party = {package_dir.name, '__future__'}
    for path in sorted(package_dir.rglob('*.py')):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules = [node.module]
            else:
                continue
            for module in modules:
                top = module.partition('.')[0]
                if top not in sys.stdlib_module_names and top not in first_party:
                    found[top].add(str(path.relative_to(package_dir.parent)))
    return dict(found)


def _parse(xml_text: str) -> ET.Element:
    """Parse package.xml keeping its comments."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    return ET.fromstring(xml_text, parser=parser)


def declared_keys(xml_text: str) -> set[str]:
    """Return the run-time dependencies of a package.xml: ``exec_depend`` and ``depend``."""
    root = _parse(xml_text)
    return {(e.text or '').strip() for tag in ('exec_depend', 'depend') for e in root.iter(tag)}


def comments(xml_text: str) -> list[str]:
    """Return the text of every XML comment of a package.xml."""
    return [e.text or '' for e in _parse(xml_text).iter() if e.tag is ET.Comment]


def dependency_problems(imports: dict[str, set[str]], xml_text: str) -> list[str]:
    """Describe every import not declared in ``xml_text`` (and every stale declaration)."""
    declared = declared_keys(xml_text)
    notes = ' '.join(' '.join(c.split()) for c in comments(xml_text))
    problems = []
    for module, files in sorted(imports.items()):
        key = ROSDEP_KEYS.get(module)
        where = ', '.join(sorted(files))
        if key is None:
            problems.append(f'import {module} ({where}): no rosdep key known; add it to '
                            'ROSDEP_KEYS and declare it in package.xml')
        elif key not in declared:
            problems.append(f'import {module} ({where}): <exec_depend>{key}</exec_depend> '
                            'missing from package.xml')
        elif key in PIP_KEYS and f'pip install {PIP_KEYS[key]}' not in notes:
            problems.append(f'{key} installs with pip: package.xml needs a comment saying '
                            f'"pip install {PIP_KEYS[key]}"')
    used = {ROSDEP_KEYS.get(module) for module in imports}
    for key in sorted(declared - used):
        problems.append(f'<exec_depend>{key}</exec_depend>: nothing under {PACKAGE}/ imports it')
    return problems


def test_package_xml_declares_every_import_of_the_package() -> None:
    imports = third_party_imports(ROOT / PACKAGE)
    assert {'rclpy', 'numpy', 'rosbags'} <= set(imports), imports     # the scan works
    problems = dependency_problems(imports, (ROOT / 'package.xml').read_text())
    assert not problems, '\n'.join(problems)


# -- the checks themselves ------------------------------------------------------------------

_XML = '''<?xml version="1.0"?>
<package format="3">
  <name>demo</name>
  {body}
</package>
'''


def _imports(tmp_path: Path, source: str) -> dict[str, set[str]]:
    package = tmp_path / 'demo'
    (package / 'sub').mkdir(parents=True)
    (package / '__init__.py').write_text('')
    (package / 'sub' / 'mod.py').write_text(source)
    return third_party_imports(package)


def test_scan_finds_every_kind_of_absolute_import(tmp_path: Path) -> None:
    found = _imports(tmp_path, '\n'.join([
        'from __future__ import annotations',
        'import os, json',                       # stdlib
        'import numpy as np',
        'from rclpy.qos import QoSProfile',
        'from . import sibling',                 # relative
        'from demo.sub import other',            # first party
        'def lazy():',
        '    import matplotlib.pyplot',         # inside a function
        'try:',
        '    import numba',
        'except ImportError:',
        '    numba = None',
    ]))
    assert set(found) == {'numpy', 'rclpy', 'matplotlib', 'numba'}
    assert found['numba'] == {'demo/sub/mod.py'}


def test_a_missing_key_and_an_unknown_import_are_reported() -> None:
    xml = _XML.format(body='<exec_depend>python3-numpy</exec_depend>')
    problems = dependency_problems({'numpy': {'a.py'}, 'scipy': {'b.py'}, 'requests': {'c.py'}},
                                   xml)
    assert len(problems) == 2
    assert 'python3-scipy' in problems[1] and 'b.py' in problems[1]
    assert 'requests' in problems[0] and 'no rosdep key' in problems[0]


def test_a_depend_counts_and_a_stale_exec_depend_is_reported() -> None:
    xml = _XML.format(body='<depend>rclpy</depend><exec_depend>python3-scipy</exec_depend>')
    assert dependency_problems({'rclpy': {'a.py'}}, xml) == [
        f'<exec_depend>python3-scipy</exec_depend>: nothing under {PACKAGE}/ imports it']


def test_a_pip_key_needs_the_comment_that_says_pip() -> None:
    imports = {'rosbags': {'bag.py'}}
    key = '<exec_depend>python3-rosbags-pip</exec_depend>'
    without = dependency_problems(imports, _XML.format(body=key))
    assert len(without) == 1 and 'pip install rosbags' in without[0]
    commented = _XML.format(body='<!-- not in apt: rosdep runs\n  pip install rosbags -->' + key)
    assert dependency_problems(imports, commented) == []
    # the comment alone does not declare it
    assert dependency_problems(imports, _XML.format(body='<!-- pip install rosbags -->'))
