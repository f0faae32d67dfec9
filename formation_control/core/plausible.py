"""Physical plausibility of received leader states and neighbour estimates.

A message that passed :func:`formation_control.core.inputs.check_input` is well formed,
but anyone on the domain can publish one. What the scenario says about the team bounds
what an honest source can send:

- the leader moves at most at its trajectory's top speed (:func:`leader.speed_bound`), so
  its position can have moved at most ``speed * dt`` since its last accepted state;
- a follower's estimate of the leader moves at most at ``|v_hat| + u`` (eq 6 with the
  bounded correction ``u``, core/estimator.py), where ``|v_hat|`` stays within the
  leader's top speed on the normalised consensus (and we allow 1.5 times it, for the
  paper's consensus and the CDE);
- the first message of a source lies within reach of where the team starts: the leader's
  initial position, widened by the largest distance between a follower's initial slot
  and it (every estimate starts at a follower's own slot or at the leader's state).

A message outside its source's reach is refused as ``implausible``. The check prices in
the communication noise of the scenario (``variant.comm_noise_std``) and a fixed slack; it
never refuses what our own nodes send (the DDS tests compare runs with the engine to
1e-9). It is not authentication: a spoofer who moves no faster than the leader can still
steer (README, threat model), but it can no longer teleport the formation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_control.core.faults import LEADER
from formation_control.core.leader import leader_state, speed_bound
from formation_control.core.params import Scenario

#: Metres added to every reach (rounding, the CDR round trip of a stamp, replays).
REACH_SLACK_M = 0.1
#: Standard deviations of the communication noise priced into the reach of each message.
NOISE_SIGMAS = 10.0
#: Margin on the leader's top speed for the speed a velocity estimate may reach.
ESTIMATE_SPEED_MARGIN = 1.5


@dataclass(frozen=True)
class Reach:
    """How far an honest source's position can be from its last accepted message.

    ``speed`` [m/s] bounds how fast its position moves, ``speed_max`` [m/s] the speed it
    may claim (its value v), ``origin`` (x, y) and ``radius`` [m] where its first message
    may be, ``slack`` [m] what every bound adds.
    """

    speed: float
    speed_max: float
    origin: tuple[float, float]
    radius: float
    slack: float

    def allows(self, step: int, values: np.ndarray, last: tuple[int, np.ndarray] | None,
               period: float) -> bool:
        """Whether the message of ``step`` fits after ``last`` (step, values) or the start."""
        if abs(float(values[3])) > self.speed_max + self.slack:
            return False
        if last is None:
            anchor, bound = np.asarray(self.origin), self.radius + self.speed * step * period
        else:
            anchor, bound = last[1][:2], self.speed * (step - last[0]) * period
        distance = float(np.hypot(*(np.asarray(values[:2], dtype=float) - anchor)))
        return distance <= bound + self.slack


class Plausibility:
    """The reach of each source of one follower, and the last message accepted from each."""

    def __init__(self, reaches: dict[int, Reach], period: float) -> None:
        """Check the sources in ``reaches`` (``LEADER`` or a neighbour id); others pass."""
        self.reaches = reaches
        self.period = period
        self.last: dict[int, tuple[int, np.ndarray]] = {}

    def check(self, source: int, step: int, values: np.ndarray) -> bool:
        """Whether a message is within reach; an accepted one becomes the next anchor."""
        reach = self.reaches.get(source)
        if reach is None:
            return True
        if not reach.allows(step, values, self.last.get(source), self.period):
            return False
        self.last[source] = (step, np.array(values[:5], dtype=float))
        return True


def team_reaches(scn: Scenario) -> dict[int, Reach]:
    """Return the reach of the leader (key ``LEADER``) and of every follower's estimate."""
    top = speed_bound(scn.leader)
    start = leader_state(scn.leader, 0.0)
    origin = (float(start[0]), float(start[1]))
    spread = 0.0
    for f in scn.followers:
        # a slot implies the leader at pose + offset (rotated for a leader-frame offset)
        pose = np.asarray(f.initial_pose[:2], dtype=float)
        spread = max(spread, float(np.hypot(*(pose - start[:2])) + np.hypot(*f.offset)))
    slack = REACH_SLACK_M + NOISE_SIGMAS * scn.variant.comm_noise_std
    reaches = {LEADER: Reach(top, top, origin, 0.0, slack)}
    v_hat = ESTIMATE_SPEED_MARGIN * top
    estimate = Reach(v_hat + scn.gains.estimator.max_position_correction, v_hat, origin,
                     spread, slack)
    reaches.update({f.id: estimate for f in scn.followers})
    return reaches
