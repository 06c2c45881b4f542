"""Destroying what a node created, whatever it is (what a lifecycle transition undoes)."""

from __future__ import annotations

from typing import Any

from rclpy.clock import JumpHandle
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer


def destroy_entity(node: Node, entity: Any) -> None:
    """Destroy a subscription, publisher, service or timer of ``node``, or unregister a clock
    jump callback."""
    if isinstance(entity, Subscription):
        node.destroy_subscription(entity)
    elif isinstance(entity, Publisher):
        node.destroy_publisher(entity)
    elif isinstance(entity, Service):
        node.destroy_service(entity)
    elif isinstance(entity, Timer):
        node.destroy_timer(entity)
    elif isinstance(entity, JumpHandle):
        entity.unregister()
    else:
        raise TypeError(f"not an entity a node destroys: {entity!r}")
