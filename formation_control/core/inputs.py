"""The one input validator: which received messages may reach the control law.

Every message a node takes from DDS (a pose, a leader state, a neighbour's estimate, a
wheel effort) is decoded by the ROS layer into an :class:`Incoming` (its control step from
the stamp, its frame ids, its values) and checked here before anything is buffered. A bad
one is dropped with a cause, one of :data:`DROP_CAUSES`, checked in this order:

- ``malformed``: the bytes could not be decoded (``None`` here);
- ``non_finite``: NaN or inf in a value or in the information age;
- ``out_of_range``: a magnitude above :data:`MAX_ABS_VALUE` (finite, but it would overflow
  the laws), or an information age outside ``[0, MAX_ABS_VALUE]``;
- ``unknown_robot_id``: frame ids that do not name the expected source;
- ``out_of_order``: a negative step, or one not after the newest accepted from the source;
- ``future_stamp``: more than ``future_steps`` after the receiver's own step;
- ``stale``: before ``oldest``, the oldest step the receiver can still use;
- ``implausible``: farther from the source's last accepted message than the source can
  move (leader states and neighbour estimates; core/plausible.py, checked by the inbox).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Largest magnitude accepted in a pose, state, estimate or effort [m, m/s, rad/s, N m].
MAX_ABS_VALUE = 1e6

#: Why an input message is dropped (it never reaches the math), in the order of the checks.
DROP_CAUSES = ('malformed', 'non_finite', 'out_of_range', 'unknown_robot_id', 'out_of_order',
               'future_stamp', 'stale', 'implausible')


class Incoming(NamedTuple):
    """A decoded input message: control step of its stamp, frame ids, values, info age."""

    step: int
    frame: str
    child: str
    values: np.ndarray
    info: float = 0.0


class Accepted(NamedTuple):
    """A message that passed every check: its step, values and information age."""

    step: int
    values: np.ndarray
    info: float


class Dropped(NamedTuple):
    """A refused message: the cause, and its step when the stamp was read (else None)."""

    cause: str
    step: int | None = None


def all_finite(values: np.ndarray) -> bool:
    """Whether every value is finite."""
    return bool(np.isfinite(values).all())


def check_input(message: Incoming | None, *, newest: int, reference: int, future_steps: int,
                frame: str | None = None, child: str | None = None,
                oldest: int | None = None) -> Accepted | Dropped:
    """Validate one decoded input message (see the module docstring for the causes).

    ``message`` is None when the bytes could not be decoded. ``newest``: the newest step
    accepted from this source (-1: none yet); ``reference``: the receiver's current step;
    ``frame`` / ``child``: the frame ids the source must name (None: not checked);
    ``oldest``: the oldest step still usable (None: no staleness check).
    """
    if message is None:
        return Dropped('malformed')
    k, msg_frame, msg_child, values, info = message
    if not (np.isfinite(values).all() and np.isfinite(info)):
        return Dropped('non_finite', k)
    if np.abs(values).max(initial=0.0) > MAX_ABS_VALUE or not 0.0 <= info <= MAX_ABS_VALUE:
        return Dropped('out_of_range', k)
    if (frame is not None and msg_frame != frame) or (child is not None and msg_child != child):
        return Dropped('unknown_robot_id', k)
    if k < 0 or k <= newest:
        return Dropped('out_of_order', k)
    if k > reference + future_steps:
        return Dropped('future_stamp', k)
    if oldest is not None and k < oldest:
        return Dropped('stale', k)
    return Accepted(k, values, float(info))
