"""What the plant reports while it waits for the ROS graph (no DDS: a stand-in plant)."""

from __future__ import annotations

from types import SimpleNamespace

from formation_control.ros import names, plant_graph


class _StandInPlant:
    """The attributes ``plant_graph.missing_endpoints`` reads, with a graph of our own."""

    fleet = ''
    wait_for_leader_match = False
    wait_for_recorder = False
    _clock_pub = SimpleNamespace(topic_name='/clock')
    _pose_pubs: list = []

    def __init__(self, publishers: dict[str, list[tuple[str, str]]]) -> None:
        self.publishers = publishers

    def expected_endpoints(self) -> list[tuple[str, str, str]]:
        return [('publisher', '/leader/state', '/leader'),
                ('publisher', '/robot_1/cmd_vel', '/robot_1/follower')]

    def resolved(self, topic: str) -> str:
        return topic

    def get_publishers_info_by_topic(self, topic: str) -> list[SimpleNamespace]:
        return [SimpleNamespace(node_name=name, node_namespace=ns)
                for name, ns in self.publishers.get(topic, [])]

    def get_subscriptions_info_by_topic(self, topic: str) -> list[SimpleNamespace]:
        return []

    def unmatched(self, pub: object) -> int:
        return 0


def test_an_endpoint_without_its_node_name_is_told_apart_from_an_absent_one() -> None:
    plant = _StandInPlant({'/leader/state': [(names.UNKNOWN_NODE_NAME,
                                              '_NODE_NAMESPACE_UNKNOWN_')]})
    missing = plant_graph.missing_endpoints(plant)
    assert missing == [
        "publisher of node '/leader' on /leader/state" + names.NAMELESS_NOTE,
        "publisher of node '/robot_1/follower' on /robot_1/cmd_vel",
    ]
    assert 'ros_discovery_info' in missing[0]


def test_named_endpoints_complete_the_graph() -> None:
    plant = _StandInPlant({'/leader/state': [('leader', '/')],
                           '/robot_1/cmd_vel': [('follower', '/robot_1')]})
    assert plant_graph.missing_endpoints(plant) == []
