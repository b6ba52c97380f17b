"""Whether the policy driving a simulator is active: the lifecycle transitions of the nodes publishing cmd_vel.

A managed policy node (policy_node) publishes ``<node>/transition_event`` (lifecycle_msgs/TransitionEvent) on
every state change, the change out of ``active`` before its deactivate callback runs: before the zero command
it sends to stop the robot. ``PolicyWatch`` subscribes to that topic for every node that publishes cmd_vel
(nodes that are not managed never publish it) and tells its owner when one leaves or re-enters ``active``, so
the simulator can end the episode the policy walked away from (a stop command must not become a step of it)
and hold the next one until the policy is back.
"""
from __future__ import annotations

from typing import Callable

from lifecycle_msgs.msg import State, TransitionEvent

from snce_nav.ros import qos

MAX_WATCHED = 64  # nodes watched at most (one subscription each)


class PolicyWatch:
    """Lifecycle transitions of ``node``'s cmd_vel publishers (``poll`` finds new ones; call it now and then).

    ``on_leave(name, label)``: node ``name`` left ``active`` for state ``label``; ``on_return(name)``: it is
    active again; ``on_change(subscriptions)``: the watch's subscriptions changed (sim_node serves them on its
    fast path, before cmd_vel, so a deactivation is seen before the stop command that follows it).
    """

    def __init__(self, node, cmd_topic: str, on_leave: Callable[[str, str], None],
                 on_return: Callable[[str], None], on_change: Callable[[list], None] = lambda subs: None) -> None:
        self.node, self.cmd_topic = node, cmd_topic
        self.on_leave, self.on_return, self.on_change = on_leave, on_return, on_change
        self.watched: dict[tuple[str, str], object] = {}
        self.inactive: set[str] = set()  # fully qualified names of publishers that left active
        self.subscriptions: list = []

    @staticmethod
    def fqn(namespace: str, name: str) -> str:
        return f"{namespace.rstrip('/')}/{name}"

    def poll(self) -> bool:
        """Subscribe to the transitions of new cmd_vel publishers; forget those that left. Whether the list of
        subscriptions changed."""
        infos = self.node.get_publishers_info_by_topic(self.node.resolve_topic_name(self.cmd_topic))
        present = {(i.node_namespace, i.node_name) for i in infos}
        self.inactive &= {self.fqn(*key) for key in present}  # a publisher that is gone holds nothing back
        changed = False
        for key in sorted(present - set(self.watched)):
            if len(self.watched) >= MAX_WATCHED:
                break
            name = self.fqn(*key)
            self.watched[key] = self.node.create_subscription(
                TransitionEvent, f"{name}/transition_event", lambda msg, name=name: self.on_transition(name, msg),
                qos.reliable(10))
            changed = True
        if changed:
            self.subscriptions = list(self.watched.values())
            self.on_change(self.subscriptions)
        return changed

    def ready(self) -> bool:
        """Every cmd_vel publisher is watched, and the transitions of each managed one (a node with a
        transition_event publisher) reach this node: the simulator starts an episode only then."""
        self.poll()
        for key, sub in self.watched.items():
            if self.node.count_publishers(sub.topic_name) > 0 and sub.get_publisher_count() < 1:
                return False
        return not self.paused

    def on_transition(self, name: str, msg: TransitionEvent) -> None:
        if msg.start_state.id == State.PRIMARY_STATE_ACTIVE and msg.goal_state.id != State.PRIMARY_STATE_ACTIVE:
            self.inactive.add(name)
            self.on_leave(name, msg.goal_state.label)
        elif msg.goal_state.id == State.PRIMARY_STATE_ACTIVE and name in self.inactive:
            self.inactive.discard(name)
            self.on_return(name)

    @property
    def paused(self) -> bool:
        """A cmd_vel publisher left active and has not come back."""
        return bool(self.inactive)
