"""How long until an observer that exists before the loop starts sees the plant's publisher.

The ROS tests watch the loop from an rclpy node in the test process, created before the node
processes; this measures, per run, the time from starting the plant process to the moment that
in-process observer counts a /servo/state publisher, against the same figure for an observer in
a separate process started at the same time as the in-process one (the baseline), and the sample
at which the controller's first command reached the plant (node process to node process).
Times are CLOCK_MONOTONIC, which all processes of the machine share.

    .venv/bin/python bench/bench_discovery.py --runs 10
"""
from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from ros_harness import CONFIG, RosGraph, RosProbe, wait_for  # noqa: E402

SYSTEM1 = CONFIG / "system1_lugre.yaml"
OBSERVER = """
import time, rclpy
rclpy.init()
node = rclpy.create_node("observer_process")
print("ready", flush=True)
while not node.count_publishers("/servo/state"):
    time.sleep(0.005)
print(f"seen {time.monotonic():.6f}", flush=True)
"""


def one_run(log_dir: Path, timeout: float = 20.0) -> dict:
    graph = RosGraph(log_dir)
    probe = RosProbe(graph, "observer_in_test_process")
    try:
        observer = graph.start("python", args=["-c", OBSERVER])
        wait_for(lambda: "ready" in observer.output(), timeout, what="observer process up")
        graph.start("controller_node", SYSTEM1)
        started = time.monotonic()
        plant = graph.start("plant_node", SYSTEM1)
        probe.spin_until(lambda: probe.node.count_publishers("/servo/state"), timeout,
                         "the in-process observer to see the plant", interval=0.005)
        in_process = time.monotonic() - started
        seen = wait_for(lambda: re.search(r"seen ([0-9.]+)", observer.output()), timeout,
                        what="the observer process to see the plant")
        first = wait_for(lambda: re.search(r"first command \(for sample (\d+)\)", plant.output()),
                         timeout, what="the plant's first command")
        return {"in_process": in_process, "process": float(seen.group(1)) - started,
                "first_command_sample": int(first.group(1))}
    finally:
        probe.close()
        graph.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--logs", type=Path, default=Path("/tmp/bench_discovery"))
    args = parser.parse_args()
    args.logs.mkdir(parents=True, exist_ok=True)
    runs = []
    for k in range(args.runs):
        run = one_run(args.logs)
        runs.append(run)
        print(f"run {k}: in-test-process observer {run['in_process']:.2f} s, observer process "
              f"{run['process']:.2f} s after the plant started; controller's first command for "
              f"sample {run['first_command_sample']}", flush=True)
    in_process = [r["in_process"] for r in runs]
    process = [r["process"] for r in runs]
    print(f"median: in-test-process observer {statistics.median(in_process):.2f} s, observer "
          f"process {statistics.median(process):.2f} s (ratio "
          f"{statistics.median(in_process) / statistics.median(process):.1f}); "
          f"{sum(t > 2.0 for t in in_process)} / {len(runs)} in-process and "
          f"{sum(t > 2.0 for t in process)} / {len(runs)} process observers took over 2 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
