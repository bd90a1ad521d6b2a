"""
The main command: the emulated servo loop as separate node processes, then a summary.

Plain process management, so that it runs without the `ros2` command line too (with it,
`ros2 launch svm_friction_ros servo_loop.launch.py` starts the same graph): it starts the plant
and controller (and the recorder, when asked and installed) with
`--ros-args --params-file config/<system>.yaml`, lets them run, stops them with SIGINT
(escalating to SIGTERM, then SIGKILL), and prints the RMS tracking error and the loop figures
that the nodes wrote to their report files.

    svm_friction_demo --system 1 --duration 20
    python -m svm_friction_ros.launch --system 2 --real-time-factor 0 --model out/model.json

Discovery is limited to this host unless --discovery subnet is given.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from .compensators import COMPENSATORS
from .loop_core import CLOCK_MODES

CONFIG_FILES = {1: "system1_lugre.yaml", 2: "system2_stribeck.yaml"}
DISCOVERY_PROFILE = "fastdds_discovery.xml"
# the name Fast DDS 2.14 (Jazzy) reads
FASTDDS_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
STOP_ESCALATION = ((signal.SIGINT, 10.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0))


def config_file(system: int) -> Path:
    """Return the system's parameter file."""
    return package_config(CONFIG_FILES[system])


def package_config(name: str) -> Path:
    """Return a file of config/: from the source tree, or from an installed share folder."""
    source = Path(__file__).resolve().parent.parent / "config" / name
    if source.exists():
        return source
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("svm_friction_ros")) / "config" / name


def node_section(config: dict, node: str) -> dict:
    """
    Return the `ros__parameters` of `node` in a parameter file's content.

    Under `/**/<node>` (any namespace, as the package's files write it) or under the bare node
    name.
    """
    for key in (f"/**/{node}", node, f"/{node}"):
        if key in config:
            return dict(config[key].get("ros__parameters", {}))
    return {}


def node_executable(name: str) -> str | None:
    """Return a node's console script: beside this Python first (a venv), then on PATH."""
    beside = Path(sys.executable).parent / name
    return str(beside) if beside.exists() else shutil.which(name)


def ros_environment(domain_id: int, discovery: str) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if discovery == "localhost" else "SUBNET"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    # nodes joining a running graph are seen in ~1 s instead of often ~3.5 s (see the file)
    env.setdefault(FASTDDS_PROFILE_VARIABLE, str(package_config(DISCOVERY_PROFILE)))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def sourced_environment(env: dict, *setup_scripts: Path) -> dict:
    """
    Return `env` after bash has sourced each of `setup_scripts`.

    `setup_scripts` are a colcon install's or the ros2 command line's setup.bash; the environment
    is read back from the shell, so that nothing the scripts set is guessed.
    """
    sources = "; ".join(f'source "${i + 1}"' for i in range(len(setup_scripts)))
    dump = subprocess.run(["bash", "-c", f"set -e; {sources}; env -0", "source",
                           *map(str, setup_scripts)],
                          env=env, capture_output=True, timeout=60, check=True).stdout
    return dict(item.split("=", 1) for item in dump.decode().split("\0") if "=" in item)


class NodeRun:
    """One node process, its output in `<out>/<name>.log`."""

    def __init__(self, name: str, command: list[str], env: dict, out: Path, preexec_fn=None):
        self.name = name
        self.log_path = out / f"{name}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(command, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True,  # our SIGINT reaches it only from us
                                     preexec_fn=preexec_fn)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, each after a grace period."""
        for sig, grace in STOP_ESCALATION:
            if not self.alive():
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                print(f"{self.name} did not stop on {sig.name}", file=sys.stderr)
        self._log.close()
        return self.proc.returncode

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


def parse_arguments(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--system", type=int, choices=sorted(CONFIG_FILES), default=1,
                        help="1: LuGre, Table 1; 2: set-valued Stribeck, Table 2")
    parser.add_argument("--duration", type=float, default=20.0, help="sample time to run [s]")
    parser.add_argument("--clock-mode", choices=CLOCK_MODES, default="paced",
                        help="paced: the plant waits for every command (deterministic); realtime: "
                             "wall-clock deadlines, for latency studies on a quiet machine")
    parser.add_argument("--real-time-factor", type=float, default=1.0,
                        help="paced: sample time per wall time, at most (0: as fast as possible)")
    parser.add_argument("--model", type=Path,
                        help="model file (trainer_node output) of the compensator; alone: an SVR "
                             "(--compensator svm)")
    parser.add_argument("--compensator", choices=COMPENSATORS,
                        help="the controller's compensator (default: svm with --model, else the "
                             "parameter file's pd)")
    parser.add_argument("--compensation-input", choices=("measured", "desired"))
    parser.add_argument("--record", action="store_true", help="also run the recorder node")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="logs, reports, bag")
    parser.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID (0-101)")
    parser.add_argument("--discovery", choices=("localhost", "subnet"), default="localhost")
    parser.add_argument("--realtime-priority", type=int, default=50, metavar="0-99",
                        help="SCHED_FIFO priority of plant and controller in realtime mode (0: "
                             "normal scheduling); measured to keep the 1 kHz loop fresh on a "
                             "loaded machine (paced runs at normal scheduling)")
    parser.add_argument("--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                        help="extra parameter, e.g. controller_node:kp:=8.0 (repeatable)")
    args = parser.parse_args(argv)
    if not 0 <= args.realtime_priority <= 99:
        parser.error("--realtime-priority must be within 0..99")
    if not 0 <= args.domain_id <= 101:
        parser.error("--domain-id must be within 0..101")
    if args.duration <= 0:
        parser.error("--duration must be > 0")
    if not 0 <= args.real_time_factor <= 1000:
        parser.error("--real-time-factor must be within 0..1000")
    for item in args.param:
        if ":" not in item.split(":=")[0]:
            parser.error(f"--param {item!r} is not NODE:NAME:=VALUE")
    return args


def loop_priority(args) -> int:
    """
    Return the loop's realtime priority: the given one in realtime mode, else 0.

    A paced loop has no deadline to miss, and flat out (factor 0) a FIFO priority would starve the
    recorder (measured: a third of the samples missing from the bag).
    """
    return args.realtime_priority if args.clock_mode == "realtime" else 0


def recorder_priority(args) -> int:
    """One below the loop's, so the loop preempts it but nothing else starves it."""
    return max(loop_priority(args) - 1, 0)


def node_parameters(args, node: str, report: Path) -> list[str]:
    """Return the `-p name:=value` overrides on top of the system's parameter file."""
    values = {"report_file": str(report), "realtime_priority": str(loop_priority(args))}
    if node == "plant_node":
        values.update({"clock_mode": args.clock_mode, "duration": repr(args.duration),
                       "real_time_factor": repr(args.real_time_factor)})
        if args.record:
            values["start_gate_node"] = "recorder_node"  # the bag then holds the run from sample 0
    else:
        values.update(compensator_parameters(args.compensator, args.model))
        if args.compensation_input:
            values["compensation_input"] = args.compensation_input
    for item in args.param:
        target, assignment = item.split(":", 1)
        if target == node:
            name, value = assignment.split(":=", 1)
            values[name] = value
    return [arg for name, value in values.items() for arg in ("-p", f"{name}:={value}")]


def compensator_parameters(compensator: str | None, model) -> dict:
    """
    Return the controller's compensator and model_path parameters for a launcher's options.

    A model file alone is an SVR's (compensator svm), as before there were other kinds; no
    option leaves both to the parameter file. The node checks the names and the file's kind.
    """
    values = {"model_path": os.path.abspath(model)} if model else {}
    compensator = compensator or ("svm" if model else None)
    if compensator:
        values["compensator"] = compensator
    return values


def run(args) -> dict:
    """Start the graph, wait for the plant to finish its duration, stop the rest, read reports."""
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = ros_environment(args.domain_id, args.discovery)
    params_file = config_file(args.system)
    names = ["controller_node", "plant_node"]
    if args.record:
        if node_executable("recorder_node") is None:
            raise SystemExit("--record: the recorder_node executable is not installed")
        names.insert(0, "recorder_node")
    runs: dict[str, NodeRun] = {}
    reports = {name: out / f"{name}_report.json" for name in names}
    for report in reports.values():
        report.unlink(missing_ok=True)
    try:
        for name in names:
            executable = node_executable(name)
            if executable is None:
                raise SystemExit(f"{name} is not installed (pip install -e . or colcon build)")
            ros_args = ["--ros-args", "--params-file", str(params_file)]
            if name == "recorder_node":
                ros_args += ["-p", f"output:={out / 'bag'}",
                             "-p", f"realtime_priority:={recorder_priority(args)}"]
            else:
                ros_args += node_parameters(args, name, reports[name])
            runs[name] = NodeRun(name, [executable, *ros_args], env, out)
        plant = runs["plant_node"]
        # a paced loop runs slower than real time on a loaded machine; allow a generous margin
        deadline = (time.monotonic() + args.duration * (10 if args.clock_mode == "paced" else 1)
                    + 30)
        while plant.alive() and time.monotonic() < deadline:
            for run_ in runs.values():
                if run_ is not plant and not run_.alive():
                    raise SystemExit(f"{run_.name} exited early:\n{run_.tail()}")
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("interrupted: stopping the nodes", file=sys.stderr)
    finally:
        for name in ("plant_node", "controller_node", "recorder_node"):  # the recorder last
            if name in runs:
                runs[name].stop()
    summary = {"system": args.system, "clock_mode": args.clock_mode, "duration": args.duration,
               "real_time_factor": args.real_time_factor, "out": str(out)}
    for name in runs:
        summary[name] = json.loads(reports[name].read_text()) if reports[name].exists() else {}
    return summary


def print_summary(summary: dict) -> None:
    plant, controller = summary.get("plant_node", {}), summary.get("controller_node", {})

    def row(label, value, unit=""):
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"  {label:<34} {text} {unit}".rstrip())

    print(f"system {summary['system']}, {summary['clock_mode']}, {summary['duration']} s "
          f"— logs and reports in {summary['out']}")
    print("tracking")
    row("RMS position error", controller.get("rms_position_error", math.nan), "rad")
    row("max |position error|", controller.get("max_abs_position_error", math.nan), "rad")
    row("commands published", controller.get("commands_published", 0))
    print("loop (plant_node)")
    row("samples integrated", plant.get("samples_integrated", 0))
    row("achieved rate", plant.get("achieved_rate_hz", math.nan), "samples/s")
    if summary["clock_mode"] == "realtime":
        row("fresh-command fraction", plant.get("fresh_command_fraction", math.nan))
        for key, label in (("period_jitter", "period jitter"),
                           ("round_trip", "state→command round trip")):
            row(f"{label} p50 / p99 / max", "{:.0f} / {:.0f} / {:.0f}".format(
                plant.get(f"{key}_p50_us", math.nan), plant.get(f"{key}_p99_us", math.nan),
                plant.get(f"{key}_max_us", math.nan)), "µs")
        row("longest period", plant.get("period_max_us", math.nan), "µs")
        row("watchdog samples (zero torque)", plant.get("watchdog_samples", 0))
    else:
        row("real-time factor (target)", "{:.3f} ({:g})".format(
            plant.get("real_time_factor", math.nan), summary.get("real_time_factor", math.nan)))
        row("time waiting for commands", 100 * plant.get("command_wait_fraction", math.nan), "%")
        row("state→command round trip p50 / p99", "{:.0f} / {:.0f}".format(
            plant.get("round_trip_p50_us", math.nan), plant.get("round_trip_p99_us", math.nan)),
            "µs")
        row("command timeouts (zero torque)", plant.get("command_timeouts", 0))
    row("bad commands", plant.get("bad_commands", 0))
    row("CPU plant / controller",
        "{:.0f} % / {:.0f} %".format(plant.get("cpu_percent", math.nan),
                                     controller.get("cpu_percent", math.nan)))
    for warning in loop_warnings(summary):
        print(f"warning: {warning}")


# below these the run is not the emulated hardware loop the paper assumes; say so with the numbers
MIN_FRESH_FRACTION = 0.9
MAX_WATCHDOG_FRACTION = 0.01


def loop_warnings(summary: dict) -> list[str]:
    """
    Return what in a realtime run's figures spoils its tracking errors.

    That is, what makes them not the controller's own.
    """
    plant = summary.get("plant_node", {})
    samples = plant.get("samples_integrated", 0)
    if summary["clock_mode"] != "realtime" or not samples:
        return []
    warnings = []
    fresh = plant.get("fresh_command_fraction", math.nan)
    if fresh < MIN_FRESH_FRACTION:
        warnings.append(f"only {fresh:.1%} of the samples had a fresh command: the machine ran "
                        "the loop late, and the paper's loop (a 2.2 ms velocity time constant) "
                        "may diverge; --clock-mode paced is the deterministic alternative")
    zeroed = plant.get("watchdog_samples", 0) / samples
    if zeroed > MAX_WATCHDOG_FRACTION:
        warnings.append(f"{zeroed:.1%} of the samples ran under the watchdog's zero torque")
    return warnings


def main(argv=None) -> int:
    args = parse_arguments(argv)
    summary = run(args)
    print_summary(summary)
    (Path(summary["out"]) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    complete = "rms_position_error" in summary.get("controller_node", {}) and \
        summary.get("plant_node", {}).get("samples_integrated", 0) > 0
    return 0 if complete else 1


if __name__ == "__main__":
    sys.exit(main())
