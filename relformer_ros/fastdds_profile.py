"""The shipped Fast DDS profile for large images: its path and the environment that applies it.

``config/fastdds_large_images.xml`` gives Fast DDS a 32 MB shared-memory segment, so a
publisher's full-size camera frames reach same-machine best-effort subscribers (its comments
say why the default loses them). Fast DDS reads the file named by ``FASTRTPS_DEFAULT_PROFILES_FILE``
(2.x; ``FASTDDS_DEFAULT_PROFILES_FILE`` for 3.x) once per process, when the first participant
is created: the variable must be in the publisher's environment before ``rclpy.init``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, MutableMapping
from pathlib import Path

from relformer_ros.resources import config_path

PROFILE_FILE = "fastdds_large_images.xml"
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""Either names the profiles file (Fast DDS 2.x reads the first, 3.x the second); we set both."""


def profile_path() -> Path:
    """The shipped profile (checkout or installed share directory)."""
    return config_path(PROFILE_FILE)


def user_has_profile(env: Mapping[str, str]) -> bool:
    """Whether ``env`` already names a profiles file (then we leave it alone)."""
    return any(env.get(var) for var in PROFILE_VARS)


def large_images_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``env`` (default ``os.environ``) with the shipped profile set, unless it
    already names a profiles file of the user's."""
    out = dict(os.environ if env is None else env)
    if not user_has_profile(out):
        path = str(profile_path())
        out.update(dict.fromkeys(PROFILE_VARS, path))
    return out


@contextlib.contextmanager
def large_images_profile(environ: MutableMapping[str, str] = os.environ) -> Iterator[None]:
    """This process uses the profile for participants created inside the block (unless the
    user set one); the variables are restored afterwards.

    Fast DDS loads profiles once per process: a participant created earlier in the process
    (another rclpy context) has already fixed them, and this changes nothing.
    """
    added = {} if user_has_profile(environ) else large_images_env({})
    saved = {k: environ.get(k) for k in added}
    environ.update(added)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                environ.pop(key, None)
            else:
                environ[key] = value
