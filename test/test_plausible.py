"""Physical plausibility of leader states and estimates (core/plausible.py, issue 9.4).

What our own nodes send is never refused (engine runs of the paper scenario, its
comparison variants, and generated teams of other graphs, sizes, trajectories and frames),
and a message that moves faster than its source can is refused, also through the inbox,
without taking the place of the honest message of its step.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from formation_control.core import engine, faults
from formation_control.core.faults import LEADER
from formation_control.core.generators import scenario_dict
from formation_control.core.inbox import Inbox
from formation_control.core.inputs import Accepted, Dropped, Incoming
from formation_control.core.leader import TRAJECTORIES, LeaderParams, peak_speed, speed_bound
from formation_control.core.params import Scenario, load_scenario, scenario_from_dict, validate
from formation_control.core.plausible import Plausibility, team_reaches

PAPER = Path(__file__).resolve().parent.parent / 'config' / 'paper.yaml'
SCN = load_scenario(PAPER)
PERIOD = SCN.scenario.control_period


def refusals(scn: Scenario, duration: float) -> int:
    """How many of an engine run's leader states and published estimates are refused."""
    run = engine.run(scn, duration=duration)
    check = Plausibility(team_reaches(scn), scn.scenario.control_period)
    refused = 0
    for k in range(run.steps):
        refused += not check.check(LEADER, k, run.leader[k])
        for n, i in enumerate(run.robot_ids):
            refused += not check.check(i, k, run.leader_estimate[k, n])
    return refused


def variant(**changes: object) -> Scenario:
    return validate(dataclasses.replace(SCN, variant=dataclasses.replace(SCN.variant,
                                                                          **changes)))


@pytest.mark.slow
@pytest.mark.parametrize('scn', [
    SCN, variant(estimator='cde'), variant(controller='smc'),
    variant(controller='backstepping'), variant(comm_noise_std=0.05)],
    ids=['paper', 'cde', 'smc', 'backstepping', 'noise'])
def test_the_paper_runs_are_never_refused(scn: Scenario) -> None:
    assert refusals(scn, 30.0) == 0


@pytest.mark.slow
@pytest.mark.parametrize('graph,n,trajectory,frame', [
    ('path', 10, 'sinusoid', 'world'), ('ring', 10, 'circle', 'leader'),
    ('random', 20, 'figure_eight', 'world'), ('star', 8, 'line', 'leader'),
    ('complete', 6, 'circle', 'world')])
def test_generated_teams_are_never_refused(graph: str, n: int, trajectory: str,
                                           frame: str) -> None:
    scn = scenario_from_dict(scenario_dict(n, graph_kind=graph, trajectory=trajectory,
                                           frame=frame, seed=3, duration=15.0))
    assert refusals(scn, 15.0) == 0


@pytest.mark.parametrize('trajectory', TRAJECTORIES)
def test_the_speed_bound_bounds_the_leader(trajectory: str) -> None:
    p = LeaderParams(trajectory=trajectory, speed=1.3, amplitude=2.0, frequency=0.7,
                     radius=4.0, speed_ramp=0.5)
    assert peak_speed(p, 60.0) <= speed_bound(p) + 1e-12


def test_a_teleport_is_refused_and_the_honest_message_still_fits() -> None:
    check = Plausibility(team_reaches(SCN), PERIOD)
    states = engine.run(SCN, duration=1.0).leader
    for k in range(50):
        assert check.check(LEADER, k, states[k])
    far = states[50].copy()
    far[0] += 5.0
    assert not check.check(LEADER, 50, far)               # 5 m in one step
    assert check.check(LEADER, 50, states[50])            # the anchor stayed at step 49
    fast = states[51].copy()
    fast[3] = 10 * speed_bound(SCN.leader)
    assert not check.check(LEADER, 51, fast)              # claims a speed it cannot have
    # after a gap the reach grows with it: 5 m is within 10 s of leader motion
    later = states[51].copy()
    later[0] += 5.0
    assert not check.check(LEADER, 51, later)
    assert check.check(LEADER, 51 + 1000, later)
    # the first message must be within reach of the start
    fresh = Plausibility(team_reaches(SCN), PERIOD)
    assert not fresh.check(LEADER, 0, far)
    assert fresh.check(LEADER, 0, states[0])


def test_the_inbox_refuses_an_implausible_message_without_losing_the_honest_one() -> None:
    model = faults.FaultModel.none(PERIOD, 0)
    inbox = Inbox(model, 1, [2, 3], True, PERIOD, True, 'world', 'leader',
                  plausibility=Plausibility(team_reaches(SCN), PERIOD))
    states = engine.run(SCN, duration=0.2).leader

    def offer(k: int, values: np.ndarray) -> Accepted | Dropped:
        return inbox.offer(LEADER, Incoming(k, 'world', 'leader', values), k, 0)

    assert isinstance(offer(0, states[0]), Accepted)
    spoof = states[1] + np.array([5.0, 0, 0, 0, 0])
    assert offer(1, spoof) == Dropped('implausible', 1)
    assert isinstance(offer(1, states[1]), Accepted)      # not "out of order"
    assert offer(1, spoof) == Dropped('out_of_order', 1)
    # an estimate of robot 2 ten metres off its start
    estimate = states[0].copy()
    estimate[0] += 40.0
    verdict = inbox.offer(2, Incoming(0, 'world', 'leader', estimate), 0, 0)
    assert verdict == Dropped('implausible', 0)
