"""
Recorder throughput: N topics of JointState at 1 kHz into recorder_node, published vs recorded.

The publisher is the test publisher of test/test_recorder.py (reliable, starts once the recorder
has matched, so every message published is one the recorder must hold). Figures: messages lost,
the recorder's CPU (share of one core and microseconds per message) and peak resident memory
from psutil, bag bytes per message. With --kill the recorder is SIGKILLed after the publisher
finished instead of stopped, `bag_repair` runs, and the loss is what one open chunk held.

    .venv/bin/python bench/bench_recorder.py                       # 6 topics x 1 kHz x 20 s
    .venv/bin/python bench/bench_recorder.py --topics 6 --duration 60 --kill
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import psutil

from svm_friction_ros.bag import BagReader

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def ros_env(domain_id: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def wait_for_text(path: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in path.read_text(errors="replace"):
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {text!r} in {path} after {timeout} s")
        time.sleep(0.05)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topics", type=int, default=6)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--chunk-size", type=int, default=256 * 1024)
    parser.add_argument("--kill", action="store_true", help="SIGKILL the recorder, then repair")
    parser.add_argument("--domain-id", type=int, default=231,
                        help="default 231: tests use 1..149 and the soak 150..230, so none is "
                             "shared")
    args = parser.parse_args()
    env, work = ros_env(args.domain_id), Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    bag, log = work / "bench", work / "recorder.log"
    count = int(args.rate * args.duration)
    with open(log, "wb") as log_file:
        recorder = subprocess.Popen(
            [str(BIN / "recorder_node"), "--ros-args", "-p", f"output:={bag}",
             "-p", f"chunk_size:={args.chunk_size}", "-p", "include_regex:=/bench/.*"],
            env=env, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            wait_for_text(log, "recording to", 60)
            process = psutil.Process(recorder.pid)
            topics = [arg for k in range(args.topics)
                      for arg in ("--topic", f"/bench/t{k}:reliable")]
            publisher = subprocess.Popen(
                [sys.executable, str(REPO / "test" / "test_recorder.py"), "publish", *topics,
                 "--count", str(count), "--rate", str(args.rate)], env=env, stdout=subprocess.PIPE)
            wait_for_text(log, f"recording /bench/t{args.topics - 1} [", 60)
            cpu_before, wall_before, peak_rss = process.cpu_times(), time.monotonic(), 0
            while publisher.poll() is None:
                peak_rss = max(peak_rss, process.memory_info().rss)
                time.sleep(0.2)
            time.sleep(0.5)
            cpu_after, wall = process.cpu_times(), time.monotonic() - wall_before
            recorder.send_signal(signal.SIGKILL if args.kill else signal.SIGINT)
            recorder.wait(30)
        finally:
            if recorder.poll() is None:
                recorder.kill()
    if args.kill:
        subprocess.run([str(BIN / "bag_repair"), str(bag)], check=True, env=env)
    with BagReader(bag) as reader:
        recorded = sum(t.message_count for t in reader.topics.values())
        size = reader.path.stat().st_size
    published = count * args.topics
    cpu = (cpu_after.user + cpu_after.system) - (cpu_before.user + cpu_before.system)
    print(f"{args.topics} topics x {args.rate:.0f} Hz x {args.duration:.0f} s, chunk "
          f"{args.chunk_size} B{', SIGKILL + bag_repair' if args.kill else ''}")
    print(f"published {published}, recorded {recorded}, lost {published - recorded}")
    print(f"recorder CPU {100 * cpu / wall:.1f} % of one core, {1e6 * cpu / max(recorded, 1):.1f} "
          f"us per message; peak RSS {peak_rss / 2**20:.0f} MiB")
    print(f"bag {size / 2**20:.2f} MiB, {size / max(recorded, 1):.1f} bytes per message "
          f"(zstd chunks); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
