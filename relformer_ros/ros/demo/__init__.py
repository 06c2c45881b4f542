"""The demo behind ``make demo``: the node in an unseen synthetic room, driven over ROS, scored.

``run_demo`` goes through these steps, logging each as it starts:

1. render the room into a mapping bag and a query bag, or reuse them while their render
   settings are unchanged (``relformer_ros.bags.synthetic``);
2. start ``relformer_localizer`` as a child process (``python -m
   relformer_ros.tools.localizer_node --ros-args ...``) on a private, loopback-only ROS graph,
   the bag's camera topics remapped onto its ``image`` and ``camera_info``; it runs its default
   ``geometry.mode`` (hybrid);
3. publish the camera's ``camera_info``, then send every n-th mapping image with its
   ground-truth pose through the ``add_anchor`` service, and save the anchors
   (``save_anchors``) for the baseline;
4. replay the query bag at its recorded rate (``bag_player``) while recording ``/pose`` and the
   node's ``localization_info`` (which method made each pose, keyed by the image stamp); the
   demo's process publishes with the Fast DDS large-images profile (``fastdds_profile``) unless
   the user named a profiles file;
5. the depth pass (``DemoConfig.depth_pass``): ``clear_anchors``, the same anchors again with
   their depth images (16UC1), the query bag replayed again. The mapping bag holds no depth
   (the bags are written from colour renders, and the render folder is not kept), so each
   anchor's depth is rendered again here from the same room at its ground-truth pose: what an
   RGB-D camera registered to the colour camera would give;
6. stop the node with SIGINT; any exit code but 0 fails the demo;
7. score the recorded poses against the query's ground truth (``relformer_ros.bags.evaluation``:
   TUM files, metrics.json, a PNG), next to the nearest-anchor baseline on the same frames as the
   first pass: the pose of the anchor that retrieval ranks first, recomputed here with the same
   model and the node's saved anchors. Each pass also counts the query frames by the method the
   node reported for them (absolute, relative, relformer, not localized, or no report: dropped
   while the node was busy)."""

from relformer_ros.ros.demo.client import DemoClient, ros_graph
from relformer_ros.ros.demo.config import (
    DEMO_SEED,
    METHOD_ROWS,
    DemoConfig,
    DemoError,
    DemoReport,
)
from relformer_ros.ros.demo.passes import add_anchors, read_mapping_pass, send_camera_info
from relformer_ros.ros.demo.run import run_demo

__all__ = [
    "DEMO_SEED",
    "METHOD_ROWS",
    "DemoClient",
    "DemoConfig",
    "DemoError",
    "DemoReport",
    "add_anchors",
    "read_mapping_pass",
    "ros_graph",
    "run_demo",
    "send_camera_info",
]
