"""Run ``relformer_localizer`` as a child process, the way users start it, on a private ROS graph.

``private_ros_env`` gives this process and its children one DDS domain of their own that only
talks over loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so a demo neither hears nor
disturbs other ROS 2 programs; ``LocalizerProcess`` starts
``python -m relformer_ros.tools.localizer_node --ros-args ...`` with its output in a log file and
stops it with SIGINT, returning its exit code.
"""

from __future__ import annotations

import os
import pathlib
import random
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from typing import Any

NODE_COMMAND = (sys.executable, "-m", "relformer_ros.tools.localizer_node")
ROS_GRAPH_KEYS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION")


class NodeProcessError(RuntimeError):
    """The node process exited (or never got ready); the message quotes the end of its log."""


def private_ros_env(
    domain_id: int | None = None, log_dir: str | pathlib.Path | None = None
) -> dict[str, str]:
    """A copy of ``os.environ`` for a private, loopback-only ROS graph.

    Args:
        domain_id: the DDS domain (default: a random one in 1-100, like the tests pick).
        log_dir: ROS_LOG_DIR of the children (default: ROS's ``~/.ros/log``).
    """
    if domain_id is None:
        domain_id = random.SystemRandom().randint(1, 100)
    if not 0 <= domain_id <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0-232, got {domain_id}")
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        RMW_IMPLEMENTATION=env.get("RMW_IMPLEMENTATION") or "rmw_fastrtps_cpp",
        PYTHONUNBUFFERED="1",
        RCUTILS_COLORIZED_OUTPUT="0",
    )
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    return env


def _yaml_value(value: Any) -> str:
    """``value`` as ROS reads a ``-p`` value (YAML): bools lower case, sequences in brackets, a
    string quoted where YAML would read it as something else (``''``, ``'true'``, ``'1.5'``)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return value if _reads_as_itself(value) else "'" + value.replace("'", "''") + "'"
    return str(value)


def _reads_as_itself(text: str) -> bool:
    """Whether YAML reads ``text`` unquoted as that very string."""
    import yaml

    if not text or text != text.strip() or any(c in text for c in ",[]{}#"):
        return False
    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def ros_args(
    params: Mapping[str, Any],
    remaps: Mapping[str, str] | None = None,
    params_file: str | pathlib.Path | None = None,
) -> list[str]:
    """``--ros-args [--params-file F] -p name:=value ... -r from:=to ...`` (values written as
    YAML; ``-p`` values override the file's)."""
    out = ["--ros-args"]
    if params_file is not None:
        out += ["--params-file", str(params_file)]
    for name, value in params.items():
        out += ["-p", f"{name}:={_yaml_value(value)}"]
    for source, target in (remaps or {}).items():
        out += ["-r", f"{source}:={target}"]
    return out


class LocalizerProcess:
    """The node in a child process; its stdout and stderr go to ``log_path``.

    Args:
        params: node parameters (``-p``).
        remaps: topic remappings (``-r``), e.g. ``{"image": "/camera/image_raw"}``.
        env: the child's environment (``private_ros_env``).
        log_path: file receiving the node's output.
        params_file: a ROS params file read before ``params`` (e.g. config/relocalizer.yaml).
    """

    def __init__(
        self,
        params: Mapping[str, Any],
        remaps: Mapping[str, str],
        env: Mapping[str, str],
        log_path: str | pathlib.Path,
        params_file: str | pathlib.Path | None = None,
        managed: bool = False,
    ) -> None:
        self.log_path = pathlib.Path(log_path)
        flags = ["--managed"] if managed else []
        self.command = [*NODE_COMMAND, *flags, *ros_args(params, remaps, params_file)]
        self._log = self.log_path.open("w")
        try:
            self.proc = subprocess.Popen(
                self.command, env=dict(env), stdout=self._log, stderr=subprocess.STDOUT
            )
        except BaseException:
            self._log.close()
            raise

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of the node's output, indented for an error message."""
        tail = self.log().rstrip().splitlines()[-lines:]
        return "\n".join("    " + line for line in tail) or "    (nothing)"

    def check_alive(self, doing: str) -> None:
        """Raise ``NodeProcessError`` if the node has exited (``doing``: what was going on)."""
        code = self.proc.poll()
        if code is not None:
            raise NodeProcessError(
                f"the node exited with code {code} while {doing}; the end of its log "
                f"({self.log_path}):\n{self.log_tail()}"
            )

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """Send ``sig`` (if still running) and wait; SIGKILL after ``timeout_s``. The exit code."""
        try:
            if self.alive():
                self.proc.send_signal(sig)
            try:
                return self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise NodeProcessError(
                    f"the node did not exit within {timeout_s:.0f} s of signal {sig}; killed. "
                    f"The end of its log ({self.log_path}):\n{self.log_tail()}"
                ) from None
        finally:
            self._log.close()

    def wait_for(self, ready: Any, timeout_s: float, doing: str, poll_s: float = 0.1) -> None:
        """Poll ``ready()`` until true; ``NodeProcessError`` if the node exits or time runs out."""
        deadline = time.monotonic() + timeout_s
        while not ready():
            self.check_alive(doing)
            if time.monotonic() > deadline:
                raise NodeProcessError(
                    f"timed out after {timeout_s:.0f} s {doing}; the end of the node's log "
                    f"({self.log_path}):\n{self.log_tail()}"
                )
            time.sleep(poll_s)
