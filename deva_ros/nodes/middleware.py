"""The Fast DDS profile of deva_ros's processes (``config/fastdds.xml``: deeper shared-memory
queues, so that a burst or a flood does not overflow the transport; RELIABILITY.md, entry 27).

Fast DDS reads FASTRTPS_DEFAULT_PROFILES_FILE when a process creates its first participant
(rclpy.init), so ``use_fastdds_profile`` runs before it. The user's own choice wins: a set
FASTRTPS_DEFAULT_PROFILES_FILE, a DEFAULT_FASTRTPS_PROFILES.xml in the working
folder (which Fast DDS loads by itself), or another middleware (RMW_IMPLEMENTATION).
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x (ROS 2 Jazzy)
LOCAL_PROFILE = "DEFAULT_FASTRTPS_PROFILES.xml"  # Fast DDS loads it from the working folder


def profile_path() -> Path:
    """The package's Fast DDS profile (the source tree's or the installed one)."""
    from deva_ros.scenarios import config_dir

    return config_dir() / "fastdds.xml"


def use_fastdds_profile(environ: MutableMapping[str, str] | None = None) -> str:
    """Point ``environ`` (default: this process's, inherited by its children) at the package's
    profile unless the user chose one; what was done, for the log ("" when nothing was)."""
    env = os.environ if environ is None else environ
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if PROFILE_VARIABLE in env or (rmw and not rmw.startswith("rmw_fastrtps")):
        return ""
    if Path(LOCAL_PROFILE).is_file():
        return ""
    path = profile_path()
    env[PROFILE_VARIABLE] = str(path)
    return f"Fast DDS profile {path} (set {PROFILE_VARIABLE} to replace it)"
