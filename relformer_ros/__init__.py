"""relformer_ros: camera relocalization in unseen environments with Relformer on ROS 2."""

import logging

__version__ = "0.1.0"

logger = logging.getLogger("relformer_ros")
logger.addHandler(logging.NullHandler())
