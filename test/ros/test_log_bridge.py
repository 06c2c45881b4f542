"""The package's Python log records through an rclpy logger, at its level of the moment."""

import logging

import rclpy.logging
from rclpy.logging import LoggingSeverity

from relformer_ros.ros.log_bridge import package_logging_to


def test_records_follow_a_level_changed_after_the_bridge_was_set_up(capfd):
    """Before: the bridge set the Python level once, from the rclpy level at start, so a level
    lowered later (``set_logger_levels``) never showed the package's debug records."""
    name = "log_bridge_probe"
    rclpy.logging.set_logger_level(name, LoggingSeverity.INFO)
    module = logging.getLogger("relformer_ros.localizer.probe")
    with package_logging_to(rclpy.logging.get_logger(name)):
        module.debug("hidden %d", 1)
        module.info("shown %d", 1)
        rclpy.logging.set_logger_level(name, LoggingSeverity.DEBUG)
        module.debug("shown %d", 2)
        rclpy.logging.set_logger_level(name, LoggingSeverity.ERROR)
        module.warning("hidden %d", 2)
        module.error("shown %d", 3)
    err = capfd.readouterr().err
    assert "hidden" not in err, err
    assert [line.split("]: ")[-1] for line in err.splitlines()] == ["shown 1", "shown 2", "shown 3"]
    assert f"[{name}.localizer.probe]" in err


def test_the_bridge_is_the_only_handler_while_set_up_and_the_old_ones_come_back(capfd):
    """A CLI's stream handler set up earlier in the process (``setup_logging``) got every record
    too: a second copy in another format, or a logging error once its stream was closed."""
    import io

    package = logging.getLogger("relformer_ros")
    closed = io.StringIO()
    stale = logging.StreamHandler(closed)
    package.addHandler(stale)
    closed.close()
    try:
        with package_logging_to(rclpy.logging.get_logger("log_bridge_only")):
            assert package.handlers and stale not in package.handlers
            logging.getLogger("relformer_ros.data.probe").warning("once")
        assert stale in package.handlers
    finally:
        package.removeHandler(stale)
    err = capfd.readouterr().err
    assert "Logging error" not in err and err.count("once") == 1, err
