"""Reproduce the Fast DDS teardown deadlock (issue "Nothing hangs"; RELIABILITY.md) in bounded
cycles, and count how often the bounded teardown of deva_ros.nodes.teardown had to end it.

``python test/teardown_repro.py --cycles 50 [--variant harness|nodes] [--lease 2]``

One cycle, in a ROS domain of its own and a fresh worker process:
- harness: the pattern of the load test. Plant and controller run at 1 kHz; the worker holds
  a node with publishers and subscriptions to them, as the test harness does; the node
  processes are killed with SIGKILL, and after a delay (spread over the cycles, to meet the
  killed participants' lease expiry) the worker destroys its node with
  deva_ros.nodes.common.shutdown (each step bounded).
- nodes: plant, controller and recorder run; the controller is killed with SIGKILL, and after
  a delay the plant and the recorder get SIGINT: their own bounded teardown runs while the
  killed participant's lease expires.

``--lease S`` gives every participant a DDS lease of S s (a Fast DDS XML profile), so the
lease of a killed participant expires within the cycle. Prints one JSON line per cycle and a
summary: cycles, how many ended normally, by the Python watchdog (the step named), by the
C backstop (status 1 with stacks), or had to be killed from outside (a hang: the goal is 0).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from deva_ros.processes import Processes, signal_group

REPO = Path(__file__).resolve().parent.parent
CYCLE_LIMIT = 90.0  # s: a worker still running after this is a hang (killed, counted)
WATCHDOG_LINE = "did not return within"
LEASE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="deva_repro_lease" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <leaseDuration><sec>{sec}</sec><nanosec>{nsec}</nanosec></leaseDuration>
      <leaseAnnouncement><sec>0</sec><nanosec>{ann}</nanosec></leaseAnnouncement>
    </discovery_config></builtin></rtps>
  </participant>
</profiles>
"""


def _env(domain: int, lease: float, tmp: Path) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")  # fmt: skip
    if lease > 0:
        xml = tmp / "lease.xml"
        sec, frac = divmod(lease, 1.0)
        xml.write_text(LEASE_XML.format(sec=int(sec), nsec=int(frac * 1e9),
                                        ann=int(min(lease / 4, 0.9) * 1e9)))  # fmt: skip
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(xml)
    return env


def _node(kind: str, env: dict[str, str], log: Path, *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", *params]
    return Processes(log.parent, env, cwd=REPO, joined=True).start(log.stem, cmd)


def _rt(rate: float) -> list[str]:
    return ["--ros-args", "-p", f"sensor_rate_hz:={rate}", "-p", f"control_rate_hz:={rate}"]


def worker(delay: float) -> int:
    """The harness variant, inside the worker: returns the bounded teardown's status."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from deva_ros import contract as c
    from deva_ros.nodes.common import shutdown, to_qos

    tmp = Path(tempfile.mkdtemp(prefix="deva_repro_"))
    env = dict(os.environ)
    procs = [_node("plant", env, tmp / "plant.log", *_rt(1000.0)),
             _node("controller", env, tmp / "controller.log", *_rt(1000.0))]  # fmt: skip
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("repro", namespace=c.NAMESPACE, context=ctx)
    executor = EventsExecutor(context=ctx)
    executor.add_node(node)
    got: list[int] = []
    for topic in ("plant_state", "controller_state"):
        node.create_subscription(JointState, topic, lambda m: got.append(1), to_qos(c.STATE_QOS))
    for topic in ("external_force", "voltage_command", "reference", "impedance"):
        t = c.TOPICS[topic]
        node.create_publisher(c.message_class(t.msgtype), topic, to_qos(t.qos))
    deadline = time.monotonic() + 40.0
    while len(got) < 200 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for proc in procs:
        signal_group(proc, signal.SIGKILL)
    end = time.monotonic() + delay
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    t0 = time.monotonic()
    shutdown("repro", 0, node=node, spinner=executor, context=ctx)
    print(json.dumps({"messages": len(got), "teardown_s": round(time.monotonic() - t0, 4)}))
    return 0


def nodes_cycle(env: dict[str, str], delay: float, tmp: Path) -> dict[str, object]:
    """The nodes variant: the plant's and the recorder's own teardown after a peer's kill."""
    bag = tmp / "bag"
    procs = {
        "recorder": _node("recorder", env, tmp / "recorder.log", "-o", str(bag)),
        "plant": _node("plant", env, tmp / "plant.log", *_rt(1000.0)),
        "controller": _node("controller", env, tmp / "controller.log", *_rt(1000.0)),
    }
    time.sleep(6.0)  # (a script, not a test: the nodes match and run)
    signal_group(procs["controller"], signal.SIGKILL)
    time.sleep(delay)
    t0 = time.monotonic()
    for name in ("plant", "recorder"):
        signal_group(procs[name], signal.SIGINT)
    result: dict[str, object] = {}
    for name in ("plant", "recorder"):
        try:
            code = procs[name].wait(timeout=CYCLE_LIMIT)
        except subprocess.TimeoutExpired:
            signal_group(procs[name], signal.SIGKILL)
            code = "hung"
        log = (tmp / f"{name}.log").read_text(errors="replace")
        result[name] = {"status": code, "watchdog": WATCHDOG_LINE in log,
                        "backstop": "Timeout (" in log}  # fmt: skip
    result["stop_s"] = round(time.monotonic() - t0, 3)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=50)
    parser.add_argument("--variant", choices=("harness", "nodes"), default="harness")
    parser.add_argument("--lease", type=float, default=2.0, help="DDS lease [s]; 0: default")
    parser.add_argument("--max-delay", type=float, default=3.0, help="kill -> teardown [s]")
    parser.add_argument("--domain", type=int, default=201, help="first ROS domain")
    parser.add_argument("--worker", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        return worker(args.worker)
    tally = {"normal": 0, "watchdog": 0, "backstop": 0, "hung": 0}
    started = time.monotonic()
    for k in range(args.cycles):
        delay = args.max_delay * k / max(args.cycles - 1, 1)
        domain = args.domain + k % 20
        with tempfile.TemporaryDirectory(prefix="deva_repro_") as name:
            tmp = Path(name)
            env = _env(domain, args.lease, tmp)
            if args.variant == "nodes":
                row = nodes_cycle(env, delay, tmp)
                ends = [row[n] for n in ("plant", "recorder")]
                kind = next(
                    (k for k in ("hung", "backstop", "watchdog")
                     if any(e["status"] == "hung" if k == "hung" else e[k] for e in ends)),
                    "normal",
                )  # fmt: skip
            else:
                cmd = [sys.executable, __file__, "--worker", str(delay)]
                proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True,
                                        start_new_session=True)  # fmt: skip
                try:
                    out, err = proc.communicate(timeout=CYCLE_LIMIT)
                    kind = ("watchdog" if WATCHDOG_LINE in err
                            else "backstop" if "Timeout (" in err else "normal")  # fmt: skip
                    row = {"status": proc.returncode, "out": out.strip()[-200:],
                           "err": err.strip()[-300:] if kind != "normal" else ""}  # fmt: skip
                except subprocess.TimeoutExpired:
                    signal_group(proc, signal.SIGKILL)
                    kind, row = "hung", {"status": "killed after the cycle limit"}
        tally[kind] += 1
        print(json.dumps({"cycle": k, "delay_s": round(delay, 3), "end": kind, **row}),
              flush=True)  # fmt: skip
    print(json.dumps({"cycles": args.cycles, "variant": args.variant, "lease_s": args.lease,
                      "wall_s": round(time.monotonic() - started, 1), **tally}))  # fmt: skip
    return 0 if tally["hung"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
