"""
How late the player publishes a 1 kHz bag on a loaded machine.

Normal scheduling against SCHED_FIFO (`realtime_priority`).

A bag of --duration seconds of /servo/state at 1 kHz is replayed into a recorder node (the
subscriber a replay usually has) while --load CPU-bound processes compete for the CPUs. The
figures are the player's own account (its report file): lateness of every message against its
due time, from a 1 µs histogram. Variants alternate for --rounds rounds, so both see the same
machine; the ratios fifo / normal are what carries over to another machine.

    .venv/bin/python bench/bench_player.py                       # 20 s, 2 rounds, load = CPUs
    .venv/bin/python bench/bench_player.py --duration 60 --load 0

The figures go to --json (default bench/results/bench_player.json).
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import statistics
import subprocess
import sys
import tempfile
import time

from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from bench_common import add_json_argument, BenchRun
from svm_friction_ros.bag import BagWriter
from svm_friction_ros.bag.metadata import qos_profile_record
from svm_friction_ros.processes import node_executable, NodeRun, ros_environment

VARIANTS = {"normal": 0, "fifo": 50}     # name: the player's realtime_priority
BUSY_LOOP = "while True: pass"


def write_bag(folder: Path, seconds: float) -> Path:
    offered = [qos_profile_record("keep_last", 10, "reliable", "volatile")]
    with BagWriter(folder) as writer:
        topic = writer.add_topic("/servo/state", "sensor_msgs/msg/JointState", offered)
        for k in range(int(seconds * 1000)):
            message = JointState(name=["joint"], position=[float(k)])
            writer.write(topic, 1_000_000_000 + k * 1_000_000, serialize_message(message))
    return folder


def replay(bag: Path, priority: int, env: dict, folder: Path, timeout: float) -> dict:
    """One replay into a recorder; the player's report."""
    folder.mkdir(parents=True)
    report = folder / "player.json"
    recorder = NodeRun("recorder_node", [node_executable("recorder_node"), "--ros-args", "-p",
                                         f"output:={folder / 'bag'}", "-p",
                                         "include_regex:=/servo/state"],
                       env, folder)
    player = NodeRun("player_node", [node_executable("player_node"), "--ros-args",
                                     "-p", f"bag:={bag}", "-p", "wait_for_subscribers:=1",
                                     "-p", "start_delay:=0.5", "-p",
                                     f"realtime_priority:={priority}",
                                     "-p", f"report_file:={report}"], env, folder)
    deadline = time.monotonic() + timeout
    while player.alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    player.stop()
    recorder.stop()
    if not report.exists():
        sys.exit(f"the player wrote no report; its log ends:\n{player.tail()}")
    return json.loads(report.read_text())


def main(argv=None) -> int:
    bench_run = BenchRun("bench_player")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of bag per replay")
    parser.add_argument("--rounds", type=int, default=2, help="replays per variant, alternating")
    parser.add_argument("--load", type=int, default=os.cpu_count(),
                        help="CPU-bound competitor processes during the replays (default: one per "
                             "CPU)")
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help=f"comma list of {', '.join(VARIANTS)} (default both)")
    add_json_argument(parser, "bench_player")
    args = parser.parse_args(argv)
    variants = {name: VARIANTS[name] for name in args.variants.split(",") if name}
    if not variants or set(args.variants.split(",")) - set(VARIANTS):
        parser.error(f"--variants: a comma list of {', '.join(VARIANTS)}")
    out = Path(tempfile.mkdtemp(prefix="bench_player_"))
    bag = write_bag(out / "source", args.duration)
    env = ros_environment(random.randint(1, 100), "localhost")
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; {args.load} busy "
          f"processes during the replays; logs in {out}")
    competitors = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(args.load)]
    results = {name: [] for name in variants}
    try:
        for round_ in range(args.rounds):
            for name, priority in variants.items():
                figures = replay(bag, priority, env, out / f"{name}_{round_}",
                                 args.duration * 3 + 60)
                results[name].append(figures)
                print(f"  {name:6s} round {round_}: {figures['published']} published, late by p50 "
                      f"{figures['lateness_p50_us']:.0f} µs, p99 {figures['lateness_p99_us']:.0f} "
                      f"µs, max {figures['lateness_max_us']:.0f} µs", flush=True)
    finally:
        for competitor in competitors:
            competitor.kill()
            competitor.wait()
    medians = {name: {key: statistics.median(r[key] for r in runs) for key in
                      ("lateness_p50_us", "lateness_p99_us", "lateness_max_us")}
               for name, runs in results.items()}
    print(f"\nmedian over {args.rounds} rounds     p50 µs    p99 µs    max µs")
    for name, m in medians.items():
        print(f"  {name:22s} {m['lateness_p50_us']:8.0f}  {m['lateness_p99_us']:8.0f}  "
              f"{m['lateness_max_us']:8.0f}")
    ratio = {}
    if len(medians) == 2:
        ratio = {key: medians["fifo"][key] / medians["normal"][key] if medians["normal"][key]
                 else float("nan")
                 for key in ("lateness_p99_us", "lateness_max_us")}
        print(f"  fifo / normal           p99 ×{ratio['lateness_p99_us']:.3f}, max "
              f"×{ratio['lateness_max_us']:.3f}")
    bench_run.write(args.json, {"duration_s": args.duration, "rounds": args.rounds,
                                "busy_processes": args.load, "replays": results,
                                "medians": medians,
                                "fifo_over_normal": ratio})
    return 0


if __name__ == "__main__":
    sys.exit(main())
