"""The package's Fast DDS profile (config/fastdds.xml): used unless the user chose one, and
really loaded by Fast DDS (its shared-memory segment and ports have the profile's sizes)."""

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


@pytest.mark.usefixtures("domain")
def test_fast_dds_loads_the_profiles_queues(tmp_path: Path) -> None:
    base = {k: v for k, v in os.environ.items() if k != PROFILE_VARIABLE}
    ours, err = mapped(base)
    assert ours["done"] and "XMLPARSER" not in err, err  # a profile Fast DDS cannot parse logs
    segments = [s for n, s in ours["files"].items() if "_port" not in n]
    ports = [s for n, s in ours["files"].items() if "_port" in n]
    assert max(segments) >= SEGMENT, ours
    assert max(ports) >= 4 * DEFAULT_PORT, ours  # port_queue_capacity 16 384 (512 by default)
    (tmp_path / "mine.xml").write_text(USER_PROFILE)
    theirs, err = mapped({**base, PROFILE_VARIABLE: str(tmp_path / "mine.xml")})
    assert not theirs["done"] and "XMLPARSER" not in err, err
    assert max(s for n, s in theirs["files"].items() if "_port" not in n) < SEGMENT / 4, theirs
