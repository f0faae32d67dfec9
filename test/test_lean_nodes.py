"""What a node process imports, and the numpy matrix exponential that replaced scipy's."""

from __future__ import annotations

import errno
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_control.core.observer import expm

HEAVY = ('numba', 'llvmlite', 'scipy', 'matplotlib')


@pytest.mark.parametrize('node', ['follower_node', 'leader_node', 'plant_node', 'markers_node'])
def test_node_modules_import_no_heavy_library(node: str) -> None:
    """A node imports neither numba, scipy nor matplotlib when its module loads.

    (The plant compiles its integrator in main, the only place it needs numba.)
    """
    code = (f'import sys, formation_control.nodes.{node}; '
            f'print(" ".join(m for m in {HEAVY!r} if m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == '', out.stdout


def test_follower_main_chooses_the_interpreted_integrator(monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    from formation_control.core import model
    from formation_control.nodes import follower_node
    from formation_control.ros import runtime

    monkeypatch.setattr(model, '_kernel', None)
    monkeypatch.setattr(runtime, 'run_node', lambda *args: 0)
    assert follower_node.main([]) == 0
    assert model._kernel == 'interpreted'


def test_expm_of_a_rotation_generator_is_the_rotation() -> None:
    theta = 2.5
    generator = np.array([[0.0, -theta], [theta, 0.0]])
    rotation = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    np.testing.assert_allclose(expm(generator), rotation, atol=1e-14)


@pytest.mark.parametrize('scale', [1e-4, 0.3, 3.0, 40.0])
def test_expm_matches_the_eigen_decomposition(scale: float) -> None:
    rng = np.random.default_rng(7)
    vectors = rng.normal(size=(6, 6))
    values = rng.uniform(-1, 1, 6) * scale
    matrix = vectors @ np.diag(values) @ np.linalg.inv(vectors)
    expected = vectors @ np.diag(np.exp(values)) @ np.linalg.inv(vectors)
    np.testing.assert_allclose(expm(matrix), expected, rtol=1e-9,
                               atol=1e-9 * np.abs(expected).max())


def test_expm_of_zero_is_the_identity() -> None:
    np.testing.assert_array_equal(expm(np.zeros((6, 6))), np.eye(6))


class _FullDisk(io.StringIO):
    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, 'No space left on device')

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, 'No space left on device')


def test_a_node_log_on_a_full_disk_loses_lines_not_the_node() -> None:
    from formation_control.ros.runtime import LossyStream

    stream = LossyStream(_FullDisk())
    print('step 1234 done', file=stream, flush=True)     # raises nothing
    assert stream.lost_chars == len('step 1234 done\n')
    healthy = LossyStream(io.StringIO())
    print('ok', file=healthy, flush=True)
    assert healthy.stream.getvalue() == 'ok\n' and healthy.lost_chars == 0


def test_guarded_streams_survive_an_unwritable_stdout(tmp_path: Path) -> None:
    """With the guard run_nodes installs, an unwritable stdout does not end the process."""
    code = ('import sys\n'
            'from formation_control.ros import runtime\n'
            'runtime.guard_output_streams()\n'
            'sys.stdout.stream.close()\n'              # as good as a full disk
            'print("lost line")\n'
            'sys.stderr.write("alive\\n")\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip().endswith('alive')
