"""The soak run of the reliability suite (``make soak``; not collected by pytest).

``python test/soak.py [--minutes 30] [--out out/soak] [--no-update]`` runs plant, controller,
reference and recorder as processes at their default rates (1 kHz, real time) in a ROS domain
of their own for ``--minutes``, with F_int steps every 30 s (fig8's values, no position step),
then stops everything, analyses the bag and writes its figures into RELIABILITY.md (between
the soak markers):

- memory: VmRSS of each process, sampled every 10 s; growth from the first tenth of the run to
  the end (criterion: < 5 %);
- lost messages: the recorder's drops and the gaps per topic in the bag (criterion: 0 dropped
  by the recorder; gaps are reported: they are periods the real-time loop missed);
- drift: the relative steady-state error |e_ss - F_int/S_d| / |F_int/S_d| per F_int segment
  (after settling), its mean over the last quarter of the run against the first quarter
  (criterion: no more than 1 percentage point worse; the level itself follows the periods the
  real-time loop misses on a loaded machine).

Exit status 0 when every criterion holds, 1 otherwise. It stops by itself.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

TEST_DIR = Path(__file__).resolve().parent
REPO = TEST_DIR.parent
sys.path.insert(0, str(TEST_DIR))
sys.path.insert(0, str(REPO))

from ros_harness import claim_domain, write_scenario  # noqa: E402

from deva_ros.processes import Processes, node_env, status_kib  # noqa: E402

MARK_START, MARK_END = "<!-- soak:start -->", "<!-- soak:end -->"
FORCES = (0.05, -0.05, 0.1, -0.1)  # N, fig8's F_int steps
STEP_EVERY = 30.0  # s
SAMPLE_EVERY = 10.0  # s between RSS samples


def soak_scenario(path: Path, seconds: float) -> Path:
    times = [STEP_EVERY * (k + 1) for k in range(int(seconds // STEP_EVERY))]
    return write_scenario(path, {
        "description": f"soak: F_int steps every {STEP_EVERY:g} s for {seconds:g} s",
        "duration": seconds + 30.0,  # the reference keeps playing past the stop
        "delta_d": {"offset": 0.0},
        "external_force": {"step_times": times,
                           "step_values": [FORCES[k % 4] for k in range(len(times))]},
    })  # fmt: skip


def run(minutes: float, out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    seconds = minutes * 60.0
    scenario = soak_scenario(out / "soak.yaml", seconds)
    domain, lock = claim_domain()
    nodes = Processes(logs, node_env(domain), cwd=REPO, joined=True)
    py = [sys.executable, "-m"]
    nodes.start("recorder", [*py, "deva_ros.nodes.recorder_node", "-o", str(out / "soak_bag"),
                             "--overwrite"])  # fmt: skip
    nodes.start("plant", [*py, "deva_ros.nodes.plant_node"])
    nodes.start("controller", [*py, "deva_ros.nodes.controller_node"])
    nodes.start("reference", [*py, "deva_ros.nodes.reference_node", "--ros-args",
                              "-p", f"scenario:={scenario}"])  # fmt: skip
    procs = nodes.procs
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in procs}
    t0 = time.monotonic()
    died = ""
    try:
        while (elapsed := time.monotonic() - t0) < seconds and not died:
            for name, proc in procs.items():
                if proc.poll() is not None:
                    died = f"{name} exited with {proc.returncode}"
                    break
                samples[name].append((elapsed, status_kib(proc.pid) or 0))
            time.sleep(min(SAMPLE_EVERY, max(0.0, seconds - elapsed)))
    finally:
        codes = nodes.stop(grace=60.0)
        lock.close()
    return {
        "minutes": minutes, "domain": domain, "died": died, "codes": codes, "rss": samples,
        "bag": out / "soak_bag", "scenario": scenario, "logs": logs,
    }  # fmt: skip


def memory_growth(samples: list[tuple[float, int]]) -> tuple[float, int, int]:
    """(growth, RSS after the first tenth [KiB], RSS at the end [KiB])."""
    if len(samples) < 2:
        return float("nan"), 0, 0
    end_t = samples[-1][0]
    early = next(kib for t, kib in samples if t >= 0.1 * end_t)
    return samples[-1][1] / early - 1.0, early, samples[-1][1]


def analyse(result: dict[str, Any]) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.analyze", str(result["bag"]), "--scenario",
         str(result["scenario"]), "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=1800, check=False,
    )  # fmt: skip
    if proc.returncode:
        raise SystemExit(f"soak: analyze failed: {proc.stderr.strip()}")
    return json.loads(proc.stdout)


def recorder_drops(logs: Path) -> str:
    lines = [x for x in (logs / "recorder.log").read_text().splitlines() if "dropped" in x]
    found = re.search(r"\d+ messages written.*", lines[-1]) if lines else None
    return found.group(0) if found else "no summary (recorder killed?)"


def figures(result: dict[str, Any], metrics: dict[str, Any]) -> tuple[str, bool]:
    rows, ok = [], not result["died"]
    for name, samples in result["rss"].items():
        growth, early, end = memory_growth(samples)
        ok &= growth < 0.05
        rows.append(f"| RSS {name} | {early / 1024:.1f} MiB -> {end / 1024:.1f} MiB | "
                    f"{100 * growth:+.2f} % | < 5 % |")  # fmt: skip
    drops = recorder_drops(result["logs"])
    ok &= " 0 dropped" in drops
    rows.append(f"| recorder | {drops} | | 0 dropped |")
    for topic in ("joint_states", "voltage_command", "plant_state"):
        r = metrics["topics"].get(topic, {})
        rows.append(
            f"| {topic} in the bag | {r.get('messages')} messages, {r.get('gaps')} gaps, "
            f"longest interval {1e3 * (r.get('max_interval') or 0):.1f} ms | "
            f"~{r.get('missing_estimate')} periods missed by the loop | reported |"
        )
    segs = [s for s in metrics["steady_state"]["segments"]
            if s["rel_error"] is not None and abs(s["F_int"]) > 0.01]  # fmt: skip
    if len(segs) >= 4:
        q = len(segs) // 4
        first = sum(abs(s["rel_error"]) for s in segs[:q]) / q
        last = sum(abs(s["rel_error"]) for s in segs[-q:]) / q
        worst = max(abs(s["rel_error"]) for s in segs)
        ok &= last - first <= 0.01
        rows.append(f"| e_ss vs F_int/S_d | mean abs error first quarter {100 * first:.2f} %, "
                    f"last quarter {100 * last:.2f} %, worst {100 * worst:.2f} % over "
                    f"{len(segs)} segments | {100 * (last - first):+.2f} points | drift <= 1 "
                    "point |")  # fmt: skip
    else:
        ok = False
        rows.append("| e_ss vs F_int/S_d | fewer than 4 force segments | | drift <= 1 point |")
    head = (f"Soak of {result['minutes']:g} min at 1 kHz (plant, controller, reference, "
            f"recorder), {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
            f"{os.getloadavg()[0]:.1f}: **{'held' if ok else 'FAILED'}**"
            + (f" ({result['died']})" if result["died"] else "") + ".\n\n")  # fmt: skip
    table = "| figure | measured | change | criterion |\n|---|---|---|---|\n" + "\n".join(rows)
    return head + table + "\n", ok


def update_reliability(text: str, path: Path = REPO / "RELIABILITY.md") -> None:
    doc = path.read_text(encoding="utf-8")
    block = f"{MARK_START}\n{text}{MARK_END}"
    if MARK_START in doc and MARK_END in doc:
        doc = doc[: doc.index(MARK_START)] + block + doc[doc.index(MARK_END) + len(MARK_END) :]
    else:
        doc = doc.rstrip("\n") + f"\n\n## Soak (`make soak`)\n\n{block}\n"
    path.write_text(doc, encoding="utf-8")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--out", type=Path, default=REPO / "out" / "soak")
    parser.add_argument("--no-update", action="store_true", help="do not edit RELIABILITY.md")
    args = parser.parse_args()
    result = run(args.minutes, args.out)
    text, ok = figures(result, analyse(result))
    print(text)
    if not args.no_update:
        update_reliability(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
