"""Over DDS: a generated team of 10 on a random graph, lockstep, equals the engine to 1e-9.

The team has offsets in the leader's frame and two leader links, so that the normalised
consensus with the leader share, the configured weights, the bounded eq 6 correction, the
leader-frame slot reference and the bounded turn command all run in the follower nodes
exactly as in the engine. One process per node.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from test_dds_system import TOLERANCE, run_recorded, truth_difference

from formation_control.core import engine, generators
from formation_control.core.angles import wrap
from formation_control.core.params import load_scenario

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def test_lockstep_run_of_a_random_team_of_10_equals_engine(tmp_path: Path) -> None:
    data = generators.scenario_dict(10, 'random', 'wedge', leader_links=2, seed=7,
                                    random_links=True, trajectory='circle', frame='leader',
                                    heading=0.7, duration=3.0)
    config = tmp_path / 'team10.yaml'
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    scn = load_scenario(config)
    assert len(scn.followers) == 10 and scn.leader_frame.all()
    # 13 processes on a shared machine: no wall-clock give-up may change what a node uses
    # (the plant holds a late follower's effort after follower_timeout), so both are long
    recorded, _ = run_recorded(tmp_path, config, 'team10', '--follower-timeout', '60',
                               '--neighbour-timeout', '30')
    reference = engine.run(scn)
    assert truth_difference(recorded, reference) < TOLERANCE
    for name in ('leader_estimate', 'effort', 'cmd', 'info_age'):
        got, want = getattr(recorded, name), getattr(reference, name)
        assert not np.isnan(got).any(), name
        diff = got - want
        if name == 'leader_estimate':
            diff[..., 2] = wrap(diff[..., 2])
        assert np.abs(diff).max() < TOLERANCE, name
    assert np.abs(recorded.cmd[..., 1]).max() <= scn.gains.kinematic.omega_max
