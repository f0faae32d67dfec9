"""Property test: default gains converge on random connected graphs of 2 to 30 followers.

Fifty fixed draws (case c uses numpy's generator seeded 1000 + c, so a failure is
reproducible by its id): N uniform in 2..30; a random spanning tree plus 0..N random extra
edges (paths, stars and trees are among them); K uniform in ceil(N/10)..max(that, N // 3)
leader links at random followers (at least one follower in ten hears the leader: at
100 Hz the consensus carries a leader that turns at 0.15 rad/s only some 5 hops deep
within a few centimetres, docs/paper-notes.md "Gain design"); a random formation (line,
wedge, circle, grid); a random trajectory (line, circle, sinusoid, figure-eight) at a
random heading; random disturbances of the paper's size; initial poses within 1 m and
0.5 rad of the slots; offsets in the world frame (the paper's). Every draw is one engine
run (``engine.run``): the batch engine runs variations of one scenario, and these have
different graphs and sizes. Asserted for every follower and step: finite, |v_cmd| <=
|v_hat0| + k1 B, |omega_cmd| <= omega_max, wheel efforts within the torque limit,
estimate steps within their bound; and within 0.1 m of its slot at the end (30 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_control.core import engine, generators
from formation_control.core.leader import slot_positions
from formation_control.core.params import scenario_from_dict

CASES = 50


def draw(case: int) -> dict:
    rng = np.random.default_rng(1000 + case)
    n = int(rng.integers(2, 31))
    fewest = math.ceil(n / 10)
    return generators.scenario_dict(
        n, 'random', str(rng.choice(generators.FORMATIONS)),
        leader_links=int(rng.integers(fewest, max(fewest, n // 3) + 1)), random_links=True,
        extra_edges=int(rng.integers(0, n + 1)), seed=int(rng.integers(2 ** 31)),
        trajectory=str(rng.choice(generators.TRAJECTORIES)),
        heading=float(rng.uniform(-np.pi, np.pi)), duration=30.0)


@pytest.mark.slow
@pytest.mark.parametrize('case', range(CASES))
def test_default_gains_converge_on_a_random_team(case):
    scn = scenario_from_dict(draw(case))
    run = engine.run(scn)
    g = scn.gains
    for name in ('truth', 'pose', 'leader_estimate', 'state_estimate', 'cmd', 'effort'):
        assert np.all(np.isfinite(getattr(run, name))), name
    v_bound = np.abs(run.leader_estimate[..., 3]) + g.kinematic.k1 * g.kinematic.B
    assert np.all(np.abs(run.cmd[..., 0]) <= v_bound + 1e-12)
    assert np.all(np.abs(run.cmd[..., 1]) <= g.kinematic.omega_max)
    assert np.all(np.abs(run.effort) <= scn.robot.wheel_torque_max)
    est, period = run.leader_estimate, scn.scenario.control_period
    step = np.linalg.norm(np.diff(est[:, :, :2], axis=0), axis=-1)
    assert np.all(step <= period * (np.abs(est[:-1, :, 3])
                                    + g.estimator.max_position_correction) + 1e-9)
    offsets = np.array([f.offset for f in scn.followers], float)
    slots = slot_positions(run.leader[-1], offsets, scn.leader_frame)
    final = np.linalg.norm(run.truth[-1, :, :2] - slots, axis=-1)
    assert final.max() < 0.1, (f'N={len(scn.followers)}, K={int((scn.leader_links > 0).sum())},'
                               f' {scn.scenario.name}, {scn.leader.trajectory}: {final.round(3)}')
