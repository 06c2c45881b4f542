"""``relformer_localizer``: the relocalization node (``--ros-args -p name:=value ...``).

``relformer_localizer`` configures and activates itself at start (a plain node);
``relformer_localizer_managed`` (or ``--managed`` before ``--ros-args``) leaves its lifecycle to
a manager: launch's ``LifecycleNode``, nav2's lifecycle manager or the ``change_state`` service.
The node lives in ``relformer_ros.ros.node``, its process set-up in ``ros.node_runner``; this is
the console-script entry point. Parameters, topics and services: docs/node.md and
``config/relocalizer.yaml``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

MANAGED_FLAG = "--managed"
STARTUP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Stop the node while it is still importing (torch, the model: a second or two) with exit 0,
as once it runs; the node installs its own handlers when rclpy is up."""


class _StartupInterruptedError(BaseException):
    """A shutdown signal arrived before the node was up (a BaseException, as KeyboardInterrupt:
    the ``except Exception`` of a library being imported must not swallow it)."""


def _stop_startup(signum: int, _frame: object) -> None:
    raise _StartupInterruptedError(signal.Signals(signum).name)


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        allow_abbrev=False,  # --man is no --managed
        usage=f"{prog} [{MANAGED_FLAG}] [--ros-args -p NAME:=VALUE --params-file FILE -r A:=B ...]",
        description="The relocalization node: camera images in, poses, TF map -> odom and "
        "/diagnostics out; services to add, remove, save and load anchors. Parameters, topics "
        "and services: docs/node.md and config/relocalizer.yaml.",
        epilog="Everything after --ros-args goes to rcl (parameters, remaps, --log-level).",
    )
    p.add_argument(
        MANAGED_FLAG,
        action="store_true",
        help="leave the lifecycle to a manager (start unconfigured), as "
        "relformer_localizer_managed does",
    )
    return p


def _own_arguments(argv: list[str], managed: bool) -> tuple[list[str], bool]:
    """(argv without the node's own flags, managed): those before ``--ros-args`` are parsed,
    an unknown one is refused (exit 2, with the usage) and ``--help`` prints it (exit 0), before
    the slow imports."""
    ros_args = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    prog = os.path.basename(argv[0]) if argv else "relformer_localizer"
    own = _parser(prog).parse_args(argv[1:ros_args])
    return argv[:1] + argv[ros_args:], managed or own.managed


def main(argv: list[str] | None = None, managed: bool = False) -> int:
    """Run the node until SIGINT/SIGTERM (managed: or its shutdown transition); ``argv``
    defaults to ``sys.argv``."""
    argv, managed = _own_arguments(list(sys.argv if argv is None else argv), managed)
    previous = {sig: signal.signal(sig, _stop_startup) for sig in STARTUP_SIGNALS}
    try:
        from relformer_ros.ros.node_runner import run  # torch and rclpy: the slow part of a start
    except _StartupInterruptedError as stopped:
        print(f"stopped by {stopped} during start-up", file=sys.stderr)
        return 0
    finally:
        _restore(previous)  # run() installs its own handlers once rclpy is up
    try:
        return run(argv, managed=managed)
    except KeyboardInterrupt:  # SIGINT in the moment before run() takes the signals
        return 0


def _restore(handlers: dict) -> None:
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


def main_managed(argv: list[str] | None = None) -> int:
    """``relformer_localizer_managed``: the node, its lifecycle left to a manager."""
    return main(argv, managed=True)


if __name__ == "__main__":
    sys.exit(main())
