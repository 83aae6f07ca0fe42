"""The package's Fast DDS profile (config/fastdds.xml): used unless the user chose one, and
really loaded by Fast DDS (its shared-memory segment, and a port it creates, have the profile's
sizes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deva_ros.nodes.middleware import LOCAL_PROFILE, PROFILE_VARIABLE, use_fastdds_profile

pytestmark = pytest.mark.timeout(120)
SEGMENT = 4 * 2**20  # B: the profile's segment_size
DEFAULT_PORT = 52_400  # B: a port file of Fast DDS's 512 descriptors (measured here)
SHM = Path("/dev/shm")
USER_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="mine" is_default_profile="true"><rtps/></participant>
</profiles>
"""
# a process's mapped Fast DDS files (segments and ports) and their sizes, after rclpy.init
MAPPED = """
import json, os
from pathlib import Path
from deva_ros.nodes.middleware import use_fastdds_profile
done = use_fastdds_profile()
import rclpy
rclpy.init()
node = rclpy.create_node("profile_probe")
names = {line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()}
shm = {n: os.stat(n).st_size for n in names if n.startswith("/dev/shm/fastrtps_")}
print(json.dumps({"done": done, "files": shm}))
"""


def test_the_profile_is_used_unless_the_user_chose_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    env: dict[str, str] = {}
    assert "fastdds.xml" in use_fastdds_profile(env)
    assert Path(env[PROFILE_VARIABLE]).name == "fastdds.xml"
    assert Path(env[PROFILE_VARIABLE]).is_file()
    env = {"RMW_IMPLEMENTATION": "rmw_fastrtps_dynamic_cpp"}
    assert use_fastdds_profile(env) and PROFILE_VARIABLE in env
    for chosen in ({PROFILE_VARIABLE: "mine.xml"}, {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        env = dict(chosen)
        assert use_fastdds_profile(env) == "" and env == chosen
    (tmp_path / LOCAL_PROFILE).write_text(USER_PROFILE)  # Fast DDS's own default file
    env = {}
    assert use_fastdds_profile(env) == "" and env == {}


def mapped(env: dict[str, str]) -> tuple[dict, str]:
    """Run MAPPED in a fresh interpreter; its result and stderr."""
    run = subprocess.run([sys.executable, "-c", MAPPED], env=env, capture_output=True,
                         text=True, timeout=60, check=True)  # fmt: skip
    return json.loads(run.stdout.strip().splitlines()[-1]), run.stderr


def user_port(domain: int) -> str:
    """The shared-memory port of ``domain``'s first participant's user traffic (its unicast
    port, RTPS 9.6.1.1: 7400 + 250 domain + 11)."""
    return f"fastrtps_port{7400 + 250 * domain + 11}"


def remove_stale_port(port: str) -> None:
    """Remove what an earlier process left of ``port`` in /dev/shm: Fast DDS reuses a port file
    that outlived its reader, with its creator's capacity (config/fastdds.xml). No process may
    map it, since its domain is this test's."""
    maps = (m / "maps" for m in Path("/proc").iterdir() if m.name.isdigit())
    users = [m.parent.name for m in maps if port in _read(m)]
    assert not users, f"processes {users} map {port} of this test's domain"
    for name in (port, f"{port}_el", f"{port}_sl", f"sem.{port}_mutex"):
        (SHM / name).unlink(missing_ok=True)


def _read(path: Path) -> str:
    """A file's text, or "" if its process has gone or hides it."""
    try:
        return path.read_text()
    except OSError:
        return ""


def test_fast_dds_loads_the_profiles_queues(tmp_path: Path, domain: int) -> None:
    base = {k: v for k, v in os.environ.items() if k != PROFILE_VARIABLE}
    port = user_port(domain)
    remove_stale_port(port)
    ours, err = mapped(base)
    assert ours["done"] and "XMLPARSER" not in err, err  # a profile Fast DDS cannot parse logs
    segments = [s for n, s in ours["files"].items() if "_port" not in n]
    assert max(segments) >= SEGMENT, ours
    assert ours["files"][str(SHM / port)] >= 4 * DEFAULT_PORT, ours  # capacity 16 384 (512)
    (tmp_path / "mine.xml").write_text(USER_PROFILE)
    theirs, err = mapped({**base, PROFILE_VARIABLE: str(tmp_path / "mine.xml")})
    assert not theirs["done"] and "XMLPARSER" not in err, err
    assert max(s for n, s in theirs["files"].items() if "_port" not in n) < SEGMENT / 4, theirs
