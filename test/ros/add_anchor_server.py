"""A real rclpy process serving relformer_interfaces/AddAnchor, for the interface test.

It counts anchors and validates the request the way the node will (map frame, unit
quaternion), so the test exercises a real request/response round trip across processes.
"""

import math
import sys

import rclpy
from rclpy.node import Node
from relformer_interfaces.srv import AddAnchor


class AnchorCounter(Node):
    def __init__(self) -> None:
        super().__init__("add_anchor_test_server")
        self._count = 0
        self.create_service(AddAnchor, "add_anchor", self._on_add)
        self.get_logger().info("ready")

    def _on_add(self, request: AddAnchor.Request, response: AddAnchor.Response):
        q = request.pose.pose.orientation
        norm = math.sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z)
        if request.pose.header.frame_id != "map":
            response.success = False
            response.message = f"pose frame '{request.pose.header.frame_id}' is not 'map'"
        elif abs(norm - 1.0) > 1e-3:
            response.success = False
            response.message = f"orientation is not a unit quaternion (norm {norm:.3f})"
        else:
            self._count += 1
            response.success = True
            response.anchor_id = self._count
            response.message = (
                f"anchor {self._count}: image {request.image.width}x{request.image.height}"
            )
        response.num_anchors = self._count
        return response


def main() -> None:
    rclpy.init(args=sys.argv)
    node = AnchorCounter()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
