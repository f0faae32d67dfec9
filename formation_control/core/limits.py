"""Range limits of a run: what this package, and this machine, can do.

Every number a scenario or an option gives is range-checked against these, so that a run
that cannot fit (10^9 control steps, a billion followers' worth of arrays, 1000 node
processes) is refused at once with a :class:`~formation_control.core.config.ConfigError`
naming the key and the limit, instead of allocating until the machine gives up. The
memory budget and the process capacity are read from this machine (``/proc/meminfo``,
``RLIMIT_AS``, ``RLIMIT_NPROC``); the other limits are fixed.
"""

from __future__ import annotations

import os
import resource
from typing import Any

from formation_control.core import config
from formation_control.core.config import ConfigError

#: Shortest control period accepted [s] (10 kHz).
MIN_CONTROL_PERIOD = 1e-4
#: Longest control period accepted [s].
MAX_CONTROL_PERIOD = 1.0
#: Longest simulated run accepted [s] (one day).
MAX_DURATION = 86400.0
#: Most control steps of one run.
MAX_STEPS = 10_000_000
#: Most plant RK4 sub-steps per control step.
MAX_PLANT_SUBSTEPS = 1000
#: Most followers of a scenario (the engine runs 1000; DDS far fewer).
MAX_FOLLOWERS = 1000
#: Bytes a recorded run holds per step and follower (RunArrays: 27 float64 values).
BYTES_PER_STEP_FOLLOWER = 27 * 8
#: Bytes a recorded run holds per step besides the followers (t, the leader's 5 values).
BYTES_PER_STEP = 6 * 8
#: Memory a node process of a run takes [bytes] (rclpy, Fast DDS, numpy: ~70 MB measured).
BYTES_PER_PROCESS = 80 * 2**20
#: Most wall seconds accepted for a timeout option (one day).
MAX_TIMEOUT_S = 86400.0
_FALLBACK_BUDGET = 2 * 2**30
_MAX_BUDGET = 8 * 2**30


def available_memory() -> int | None:
    """Memory this process may still take [bytes]: MemAvailable, capped by RLIMIT_AS."""
    avail: int | None = None
    try:
        with open('/proc/meminfo', encoding='ascii') as meminfo:
            for line in meminfo:
                if line.startswith('MemAvailable:'):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        avail = None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        avail = soft if avail is None else min(avail, soft)
    return avail


def memory_budget() -> int:
    """Bytes a run's recorded arrays may take: half of what is available, at most 8 GiB."""
    avail = available_memory()
    return _FALLBACK_BUDGET if avail is None else min(_MAX_BUDGET, avail // 2)


def run_bytes(steps: int, followers: int) -> int:
    """Bytes of the recorded arrays of a run of ``steps`` steps and ``followers`` followers."""
    return steps * (followers * BYTES_PER_STEP_FOLLOWER + BYTES_PER_STEP)


def _mib(n: float) -> str:
    return f'{n / 2**20:.0f} MiB'


def check_follower_list(followers: Any) -> None:
    """Refuse a ``followers`` section that is not a list of 1 to MAX_FOLLOWERS entries."""
    if not isinstance(followers, list) or not 0 < len(followers) <= MAX_FOLLOWERS:
        raise ConfigError('followers', f'expected a list of 1 to {MAX_FOLLOWERS} followers')


def check_settings(settings: Any, followers: int) -> None:
    """Check a scenario's ``Settings`` (duration, control_period, plant_substeps) for a run."""
    check_run(config.positive(settings.duration, 'scenario.duration'),
              config.positive(settings.control_period, 'scenario.control_period'),
              config.integer(settings.plant_substeps, 'scenario.plant_substeps', 1), followers)


def check_run(duration: float, control_period: float, plant_substeps: int,
              followers: int) -> None:
    """Refuse a run this package or machine cannot do; ConfigError naming the key."""
    if not MIN_CONTROL_PERIOD <= control_period <= MAX_CONTROL_PERIOD:
        raise ConfigError('scenario.control_period', f'must be in [{MIN_CONTROL_PERIOD}, '
                          f'{MAX_CONTROL_PERIOD}] s, got {control_period!r}')
    if not control_period <= duration <= MAX_DURATION:
        raise ConfigError('scenario.duration', f'must be in [control_period, {MAX_DURATION}] '
                          f's, got {duration!r}')
    if plant_substeps > MAX_PLANT_SUBSTEPS:
        raise ConfigError('scenario.plant_substeps', f'must be <= {MAX_PLANT_SUBSTEPS}, got '
                          f'{plant_substeps}')
    if followers > MAX_FOLLOWERS:
        raise ConfigError('followers', f'{followers} followers, more than the '
                          f'{MAX_FOLLOWERS} supported')
    steps = int(round(duration / control_period)) + 1
    if steps > MAX_STEPS:
        raise ConfigError('scenario.duration', f'{steps} control steps (duration / '
                          f'control_period), more than the {MAX_STEPS} supported')
    need, budget = run_bytes(steps, followers), memory_budget()
    if need > budget:
        raise ConfigError('scenario.duration', f'{steps} steps x {followers} followers need '
                          f'{_mib(need)} of arrays, more than the {_mib(budget)} this machine '
                          'can spare; shorten the run or lengthen control_period')


def process_capacity() -> int:
    """Node processes this machine can start now (free memory, RLIMIT_NPROC)."""
    avail = available_memory()
    capacity = (avail if avail is not None else _FALLBACK_BUDGET) // BYTES_PER_PROCESS
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    if soft != resource.RLIM_INFINITY:
        capacity = min(capacity, max(0, soft - _processes_of_user()))
    return int(capacity)


def _processes_of_user() -> int:
    """Count the processes of this user (a lower bound: 0 if /proc cannot be read)."""
    uid, count = os.getuid(), 0
    try:
        for entry in os.scandir('/proc'):
            if entry.name.isdigit():
                try:
                    count += entry.stat().st_uid == uid
                except OSError:
                    continue
    except OSError:
        return 0
    return count


def check_processes(processes: int, followers: int) -> None:
    """Refuse a multi-process run of more processes than this machine can start."""
    capacity = process_capacity()
    if processes > capacity:
        raise ConfigError('followers', f'{followers} followers need {processes} node '
                          f'processes; this machine can start about {capacity} now '
                          f'({BYTES_PER_PROCESS // 2**20} MiB each); use --single-process')
