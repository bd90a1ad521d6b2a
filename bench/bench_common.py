"""
What every bench shares: its JSON results file, and a few lines of process and rclpy plumbing.

A bench script's own folder is on `sys.path` when it runs, so `import bench_common` works
without any path manipulation; the package itself is imported as installed (`pip install -e .`).

Each bench writes the figures it prints to `--json PATH` (default
`bench/results/<bench name>.json`), together with the date, the machine (CPU count, model name,
load average at start and end), the exact command line and the git commit, so that
docs/performance.md can quote a file rather than a terminal.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import random
import shlex
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
CONFIG = REPO / "config"


def add_json_argument(parser: argparse.ArgumentParser, bench: str) -> None:
    """Add `--json PATH`, by default bench/results/<bench>.json."""
    default = RESULTS / f"{bench}.json"
    parser.add_argument("--json", type=Path, default=default,
                        help=f"write the figures here (default {default.relative_to(REPO)})")


def cpu_model() -> str:
    """Return the first `model name` of /proc/cpuinfo ('' where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def git_commit() -> dict:
    """Return the checked-out commit and the tracked files that differ from it."""
    def git(*args) -> str:
        try:
            return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True,
                                  text=True, timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    changed = git("status", "--porcelain", "--untracked-files=no", "--", "svm_friction_ros",
                  "bench", "config")
    return {"commit": git("rev-parse", "HEAD").strip(),
            "uncommitted": [line[3:] for line in changed.splitlines() if line.strip()]}


def _finite(value):
    """Return JSON-safe data: NaN and infinities become None, paths and tuples plain values."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


class BenchRun:
    """The facts of one bench invocation, taken at its start; `write` adds figures and the end."""

    def __init__(self, bench: str | None = None):
        self.bench = bench or Path(sys.argv[0]).stem
        self.started = time.time()
        self.load_start = os.getloadavg()
        self.command = shlex.join(getattr(sys, "orig_argv", [sys.executable, *sys.argv]))

    def facts(self) -> dict:
        return {
            "bench": self.bench,
            "date": time.strftime("%Y-%m-%d %H:%M:%S %z", time.localtime(self.started)),
            "command": self.command,
            "cwd": os.getcwd(),
            **git_commit(),
            "machine": {"cpus": os.cpu_count(), "cpu_model": cpu_model(),
                        "load_average_start": [round(x, 2) for x in self.load_start],
                        "load_average_end": [round(x, 2) for x in os.getloadavg()]},
            "wall_s": round(time.time() - self.started, 1),
        }

    def write(self, path: Path | None, figures: dict) -> Path | None:
        """Write the facts and `figures` to `path` (None: nowhere); say where on stdout."""
        if path is None:
            return None
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        document = {**self.facts(), "figures": _finite(figures)}
        path.write_text(json.dumps(document, indent=1, ensure_ascii=False, default=str) + "\n")
        print(f"figures in {path}")
        return path


# --- processes and rclpy, for the benches that watch a graph ----------------------------------

def free_domain_id() -> int:
    """Return a ROS domain in 1..100, pid-salted so concurrent runs rarely share one."""
    return random.Random(os.getpid() * 7919 + time.monotonic_ns()).randint(1, 100)


class Probe:
    """An rclpy node in this process, on its own context and domain, to watch a graph."""

    def __init__(self, domain_id: int, name: str):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def collect(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe and append every received message to the returned list."""
        received: list = []
        self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def spin_until(self, condition, timeout: float, what: str = "condition",
                   interval: float = 0.05):
        """Receive until `condition()` is truthy, checking it every `interval` seconds."""
        deadline = time.monotonic() + timeout
        while not (value := condition()):
            if time.monotonic() >= deadline:
                raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
            until = min(time.monotonic() + interval, deadline)
            while time.monotonic() < until:
                self.executor.spin_once(timeout_sec=0.01)
        return value

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
