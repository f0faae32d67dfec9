"""Who a follower node is: its id, neighbours and leader link, gains overridden."""

from __future__ import annotations

from typing import Any

from formation_control.core import config
from formation_control.core.config import ConfigError
from formation_control.core.params import Scenario, gain_values, with_overrides
from formation_control.ros import parameters
from formation_control.ros.names import follower_namespace, robot_id_of_namespace
from formation_control.ros.parameters import ParamSpec

ROBOT_ID = ParamSpec('robot_id', 0, 'id of this follower in the scenario (default: from the '
                     'namespace .../robot_<id>)', config.integer, read_only=True)
NEIGHBOUR_IDS = ParamSpec('neighbour_ids', [0], 'graph neighbours whose leader estimates this '
                          'follower subscribes to (default: the scenario\'s)', config.int_list,
                          read_only=True)
LEADER_LINK = ParamSpec('leader_link', 0.0, 'weight a_i0 of the link to the leader (default: '
                        'the scenario\'s)', config.number, read_only=True)


def declare_robot(self: Any, scn: Scenario) -> tuple[Scenario, int, list[int]]:
    """Declare who the follower node ``self`` is: (scenario with overrides, id, neighbours).

    ``leader_link`` and the gains ``gains.<section>.<name>`` default to the scenario's
    values; overrides build a modified scenario that is validated again (ConfigError).
    """
    namespace_id = robot_id_of_namespace(self.get_namespace())
    robot_id = self.declare(ROBOT_ID._replace(
        default=namespace_id if namespace_id is not None else 0))
    if robot_id == 0:
        raise ConfigError('robot_id', 'required parameter missing: the follower id '
                          f'(one of {scn.robot_ids}); -p robot_id:=N or namespace /robot_N')
    spec = scn.follower(robot_id)
    if namespace_id is not None and namespace_id != robot_id:
        raise ConfigError('robot_id', f'{robot_id} but the node runs in namespace '
                          f'{self.get_namespace()}')
    if namespace_id is None:
        self.get_logger().warn(
            f'running outside the robot namespace: start with -r __ns:='
            f'{follower_namespace(robot_id)} so that the plant finds this follower')
    graph_neighbours = scn.neighbours_of(robot_id)
    neighbour_ids = self.declare(NEIGHBOUR_IDS._replace(default=list(graph_neighbours)))
    for j in neighbour_ids:
        if j not in graph_neighbours:
            raise ConfigError('neighbour_ids', f'robot {j} is not a graph neighbour of '
                              f'robot {robot_id} (a_ij = 0); neighbours are '
                              f'{list(graph_neighbours)}')
    if len(set(neighbour_ids)) != len(neighbour_ids):
        raise ConfigError('neighbour_ids', f'duplicate ids in {neighbour_ids}')
    defaults = {'leader_link': float(spec.leader_link), **gain_values(scn)}
    changes = {}
    for key, default in defaults.items():
        spec = (LEADER_LINK._replace(default=default) if key == 'leader_link'
                else parameters.gain_spec(key, default))
        value = self.declare(spec)
        if value != default:
            changes[key] = value
    if changes:
        scn = with_overrides(scn, changes, robot_id)
        self.get_logger().info('parameter overrides: '
                               + ', '.join(f'{k}={v}' for k, v in changes.items()))
    return scn, robot_id, neighbour_ids
