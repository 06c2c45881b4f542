"""``relformer_localizer``: the relocalization node (``--ros-args -p name:=value ...``).

``relformer_localizer`` configures and activates itself at start (a plain node);
``relformer_localizer_managed`` (or ``--managed`` before ``--ros-args``) leaves its lifecycle to
a manager: launch's ``LifecycleNode``, nav2's lifecycle manager or the ``change_state`` service.
The node and its rclpy set-up live in ``relformer_ros.ros.node`` (the only rclpy code); this is
the console-script entry point. Parameters, topics and services: docs/node.md and
``config/relocalizer.yaml``.
"""

from __future__ import annotations

import sys

from relformer_ros.ros.node import run

MANAGED_FLAG = "--managed"


def main(argv: list[str] | None = None, managed: bool = False) -> int:
    """Run the node until SIGINT/SIGTERM (managed: or its shutdown transition); ``argv``
    defaults to ``sys.argv``."""
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    if MANAGED_FLAG in argv[:ros_args]:
        argv.remove(MANAGED_FLAG)
        managed = True
    return run(argv, managed=managed)


def main_managed(argv: list[str] | None = None) -> int:
    """``relformer_localizer_managed``: the node, its lifecycle left to a manager."""
    return main(argv, managed=True)


if __name__ == "__main__":
    sys.exit(main())
