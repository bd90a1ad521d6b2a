"""
How long a node takes to exit on SIGINT while something subscribes to it.

A stopping node waits (at most 5 s) until its reliable publishers' last samples are acknowledged,
so that a recorder gets the end of the run. A reader acknowledges only when the writer sends a
heartbeat: Fast DDS's default is one every 3 s, the package profile sets 100 ms. This compares the
package profile with the same file without its `data_writer` section, alternating, in one
invocation: each run starts the node (system 1 parameters) on a domain of its own, waits for its
first /diagnostics in a subscriber of this process, sends SIGINT and times the exit.

    .venv/bin/python bench/bench_shutdown.py --runs 6
"""
from __future__ import annotations

import argparse
from pathlib import Path
import re
import signal
import statistics
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from ros_harness import CONFIG, RosGraph, RosProbe, wait_for  # noqa: E402

from svm_friction_ros.launch import (DISCOVERY_PROFILE, FASTDDS_PROFILE_VARIABLE,  # noqa: E402
                                     package_config)

NODES = ("plant_node", "controller_node")


def stop_time(executable: str, profile: Path, logs: Path) -> float:
    """Seconds from SIGINT to the node's exit."""
    from diagnostic_msgs.msg import DiagnosticArray

    graph = RosGraph(logs)
    graph.env[FASTDDS_PROFILE_VARIABLE] = str(profile)
    probe = RosProbe(graph, "shutdown_probe")
    try:
        diagnostics = probe.collect(DiagnosticArray, "/diagnostics")
        node = graph.start(executable, CONFIG / "system1_lugre.yaml")
        probe.spin_until(lambda: diagnostics, 30.0, f"{executable}'s first diagnostics")
        start = time.monotonic()
        node.send_signal(signal.SIGINT)
        wait_for(lambda: not node.alive(), 30.0, what=f"{executable} to exit")
        return time.monotonic() - start
    finally:
        probe.close()
        graph.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--runs", type=int, default=6,
                        help="runs per profile and node, alternating")
    parser.add_argument("--logs", type=Path, default=Path("/tmp/bench_shutdown"))
    args = parser.parse_args()
    args.logs.mkdir(parents=True, exist_ok=True)
    package_profile = package_config(DISCOVERY_PROFILE)
    without = args.logs / "without_writer_heartbeat.xml"
    without.write_text(re.sub(r"\s*<data_writer.*?</data_writer>", "", package_profile.read_text(),
                              flags=re.DOTALL))
    profiles = {"package profile": package_profile, "3 s heartbeat": without}
    times = {(name, node): [] for name in profiles for node in NODES}
    for k in range(args.runs):
        order = list(profiles.items()) if k % 2 == 0 else list(profiles.items())[::-1]
        for name, profile in order:
            for node in NODES:
                times[name, node].append(stop_time(node, profile, args.logs))
                print(f"run {k}, {name}, {node}: exit {times[name, node][-1]:.2f} s after SIGINT",
                      flush=True)
    print()
    for node in NODES:
        medians = {name: statistics.median(times[name, node]) for name in profiles}
        print(f"{node:16s} " + ", ".join(f"{name}: median {medians[name]:.2f} s, max "
                                         f"{max(times[name, node]):.2f} s" for name in profiles)
              + f"; ratio ×{medians['package profile'] / medians['3 s heartbeat']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
