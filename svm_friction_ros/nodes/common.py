"""
What the plant and controller nodes share.

Sample stamps, QoS, executors, the node lifecycle, parameter descriptors and diagnostics.

Kept in one place so that both ends of the loop agree on the stamp ↔ sample mapping and on the
QoS of the latency-critical topics.
"""
from __future__ import annotations

import ctypes
import json
import os
from pathlib import Path
import signal
import sys
import threading
import time
from typing import NamedTuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from svm_friction_ros.files import ensure_writable
from svm_friction_ros.validation import choice

JOINT_NAME = "servo"
EXECUTORS = ("events", "single_threaded")
_PROCESS_START = time.monotonic()


# --- sample time ↔ stamp --------------------------------------------------------------------

def time_msg(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def joint_state(*fields: str) -> JointState:
    """
    Return a JointState for the servo joint with one-element arrays in `fields`, reused per sample.

    Only the values and the stamp change, so no lists are built in the 1 kHz path.
    """
    msg = JointState()
    msg.name = [JOINT_NAME]
    for name in fields:
        setattr(msg, name, [0.0])
    return msg


# --- transport --------------------------------------------------------------------------------

QOS_OVERRIDES = QoSOverridingOptions.with_default_policies()   # history, depth, reliability
PUBLISHER_HISTORY = 10000
"""Samples a reliable loop publisher keeps for readers that have not acknowledged them yet: 10 s
at 1 kHz, 6 s of a loop running flat out. A recorder descheduled for longer than the history
loses samples in the middle of a run: with 2,000, 1 of 7 paced runs at factor 0 beside two
CPU-bound processes lost up to 392 samples of a topic, with 10,000 none of 9 (docs/reliability.md).
Only samples not yet acknowledged are held, so the depth costs memory only while a reader lags."""


def loop_qos(publisher: bool = False) -> QoSProfile:
    """
    Return the QoS of the loop topics: reliable keep-last.

    So a recorder on the same topics loses nothing.

    Readers keep a short queue (the newest state matters); publishers keep PUBLISHER_HISTORY for
    slow readers. Users change it through rclpy's QoS overrides (QOS_OVERRIDES), e.g.
    `qos_overrides./servo/state.publisher.reliability: best_effort`.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=PUBLISHER_HISTORY if publisher else 10,
                      reliability=ReliabilityPolicy.RELIABLE)


def loop_publisher(node, msg_type, topic: str):
    """
    Return a loop topic's publisher, its history, depth and reliability overridable.

    Through read-only `qos_overrides.<topic>.publisher.*` parameters, as rosbag2 and ros2_control
    offer them.
    """
    return node.create_publisher(msg_type, topic, loop_qos(publisher=True),
                                 qos_overriding_options=QOS_OVERRIDES)


def loop_subscription(node, msg_type, topic: str, callback):
    """Return a loop topic's subscription, overridable as loop_publisher's (`….subscription.*`)."""
    return node.create_subscription(msg_type, topic, callback, loop_qos(),
                                    qos_overriding_options=QOS_OVERRIDES)


def publish_if_read(publisher, msg: JointState, stamp: Time, **values: float) -> None:
    """
    Fill a reused one-joint message (field=value) and publish it, only while a reader is matched.

    a publish without one still costs ~17 µs, and the analysis topics are off the loop's critical
    path (bench/bench_paced.py). A reader that joins later gets the samples from then on, as it
    would anyway.
    """
    if publisher.get_subscription_count():
        msg.header.stamp = stamp
        for field, value in values.items():
            getattr(msg, field)[0] = value
        publisher.publish(msg)


def make_executor(kind: str):
    """Return the C++ EventsExecutor (no wait-set rebuild per callback) or rclpy's default one."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def run_node(node_class, args=None, **node_arguments) -> int:
    """Run one node (see run_nodes); `node_arguments` go to its constructor."""
    return run_nodes([(node_class.NAME, lambda: node_class(**node_arguments))], args)


def run_nodes(factories, args=None) -> int:
    """
    Run nodes on one executor: init → spin until SIGINT/SIGTERM or one `finished` → `stop()`s.

    The one lifecycle of every node, alone or several in one process (the loop container).
    `factories` are (name, constructor) pairs; a node has the end hook `stop()` (write the
    report, close the bag), and optionally `finished` (a Future, for nodes that end on their own),
    `exit_status`, `executor_kind` (see make_executor; the first node's counts, another one is
    said to be unused; default single_threaded) and `spin_once(executor)` (the plant's own
    turn, which runs the samples and turns the executor for every node). Returns the exit
    status: 1 when a node refused to start (the reason on stderr), else the highest
    `exit_status`.

    Spins with spin_once in a loop rather than spin(): rclpy 7.1's EventsExecutor.spin() does
    not return when the context is shut down (measured: SIGINT leaves it busy-looping), while
    spin_once raises ExternalShutdownException as it should.
    """
    stop = init_stoppable(args)
    nodes = []
    for name, factory in factories:
        node = create_or_report(name, factory)
        if node is None:
            for started in nodes:
                started.destroy_node()
            rclpy.try_shutdown()
            return 1
        nodes.append(node)
    kind = getattr(nodes[0], "executor_kind", "single_threaded")
    for node in nodes[1:]:
        if getattr(node, "executor_kind", kind) != kind:
            node.get_logger().warn(f"executor {node.executor_kind} is not used: the nodes of this "
                                   f"process run on {nodes[0].get_name()}'s {kind}")
    executor = make_executor(kind)
    for node in nodes:
        executor.add_node(node)
    finished = [node.finished for node in nodes if getattr(node, "finished", None) is not None]
    turns = [node.spin_once for node in nodes if hasattr(node, "spin_once")]
    turn = turns[0] if turns else (lambda ex: ex.spin_once(timeout_sec=0.05))
    try:
        while rclpy.ok() and not stop.is_set() and not any(f.done() for f in finished):
            turn(executor)
        if any(f.done() for f in finished):
            linger(executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.stop()
        flush_publishers(nodes, executor)
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return max(getattr(node, "exit_status", 0) for node in nodes)


LINGER = 0.5


def linger(executor, stop: threading.Event, seconds: float = LINGER) -> None:
    """
    Keep answering for a moment after the node ended on its own, unless stopped meanwhile.

    A service answer (the player's `resume` that let a paused bag end) is handed to Fast DDS as
    the callback returns; a process that exits at once can take it along unsent, and its client
    waits in vain (seen under CPU load). A reader that missed it asks again on the writer's next
    heartbeat (100 ms in the package's profile), hence 0.5 s.
    """
    deadline = time.monotonic() + seconds
    while rclpy.ok() and not stop.is_set() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))


def init_stoppable(args=None) -> threading.Event:
    """
    Call rclpy.init where SIGINT and SIGTERM only set the returned Event.

    Instead of shutting the context down at once, so a node can still hand its last samples to the
    recorder (or close its bag) before it exits. A flag, not KeyboardInterrupt: the signal is
    mostly delivered inside a callback, where the C++ EventsExecutor catches and logs the
    exception, and the node would never stop.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def create_or_report(name: str, node_factory):
    """
    Return the node, or None after one line on stderr that says what is wrong (never a traceback).

    A node's constructor raises ValueError (ModelFileError, the config errors) for a parameter or
    file it cannot start with, rclpy a ParameterException for a value outside its descriptor's
    range; both messages name the parameter.
    """
    try:
        return node_factory()
    except (ValueError, ParameterException) as error:
        print(f"{name}: cannot start: {error}", file=sys.stderr)
        return None


FLUSH_STEP = Duration(seconds=0.01)


FLUSH_TIMEOUT = 2.0     # s: four times the slowest flush measured (see flush_publishers)


def flush_publishers(nodes, executor, timeout: float = FLUSH_TIMEOUT) -> None:
    """
    Wait (bounded) until every reliable publisher of `nodes` has its samples acknowledged.

    So a reader that fell behind — the recorder on a loaded machine — still gets the end of the
    run. Readers acknowledge (and ask again for lost samples) only on the writer's heartbeat: every
    100 ms in the package's Fast DDS profile, so this takes ~0.3 s (3 s heartbeats, Fast DDS's
    default, made it 3.2 s: bench/bench_shutdown.py; 0.5 s at most at a load average of 6). The
    deadline is one for all publishers: a reader killed with SIGKILL never acknowledges until its
    lease ends (20 s), so a node it read from takes the whole deadline to exit. The executor keeps
    turning meanwhile, so the node's services answer until it exits (a blocking wait left a
    stopping node discovered but silent for up to 5 s: bench/bench_services.py).
    """
    if not rclpy.ok(context=nodes[0].context):
        return
    deadline = time.monotonic() + timeout
    pending = [publisher for node in nodes for publisher in node.publishers]
    while pending and time.monotonic() < deadline:
        pending = [p for p in pending if not p.wait_for_all_acked(FLUSH_STEP)]
        if pending:
            executor.spin_once(timeout_sec=FLUSH_STEP.nanoseconds * 1e-9)


def reduce_timer_slack() -> None:
    """
    Let this thread's sleeps end within 1 µs of their deadline.

    Instead of Linux's default 50 µs slack (prctl PR_SET_TIMERSLACK); a no-op where prctl is
    missing.
    """
    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def apply_scheduling(cpu: int, priority: int) -> None:
    """
    Pin every thread of this process to `cpu` and give them SCHED_FIFO `priority`.

    Every thread: the DDS ones too. `cpu` -1: leave free; `priority` 0: normal scheduling. Threads
    started later inherit both.

    On a loaded machine a normal thread waiting for the CPU misses its 1 ms slot; a FIFO
    thread preempts the others at once (Linux still reserves 5 % of each second for them).
    """
    for task in os.listdir("/proc/self/task"):
        tid = int(task)
        if cpu >= 0:
            os.sched_setaffinity(tid, {cpu})
        if priority > 0:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))  # PermissionError


# --- parameters ---------------------------------------------------------------------------------

def describe(description: str, *, low: float | None = None, high: float | None = None,
             integer: bool = False, read_only: bool = False, choices=()) -> ParameterDescriptor:
    """Return a ParameterDescriptor with an optional range and the allowed choices in its text."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        descriptor.additional_constraints = "one of: " + ", ".join(choices)
    if low is not None:
        if integer:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                                  to_value=float(high), step=0.0)]
    return descriptor


class Param(NamedTuple):
    """
    One row of a node's parameter table: its declaration, descriptor and check in one place.

    `limits` (low, high) are inclusive and also refuses NaN (rclpy's descriptor check); `choices`
    are checked at start and listed in the descriptor; only `live` parameters may change while
    the node runs. Integer defaults give integer parameters.
    """

    name: str
    default: object
    description: str
    limits: tuple | None = None
    choices: tuple = ()
    live: bool = False


def declare_table(node, table) -> dict:
    """
    Declare every row of `table`; return {name: value}, the choices checked.

    A value given with --ros-args that breaks its limits raises rclpy's ParameterException, a bad
    choice ValueError: create_or_report prints either as one line naming the parameter.
    """
    values = {}
    for row in table:
        low, high = row.limits or (None, None)
        descriptor = describe(row.description, low=low, high=high,
                              integer=type(row.default) is int, read_only=not row.live,
                              choices=row.choices)
        values[row.name] = node.declare_parameter(row.name, row.default, descriptor).value
    check_choices(table, values)
    return values


def check_choices(table, values: dict) -> None:
    """Raise ValueError for the first value in `values` that is not one of its row's choices."""
    for row in table:
        if row.choices and row.name in values:
            choice(row.name, values[row.name], row.choices)


class LoopOptions(NamedTuple):
    executor: str
    report_file: str


REALTIME_PRIORITY = Param("realtime_priority", 0,
                          "SCHED_FIFO priority of the process (0: normal scheduling)", (0, 99))
REPORT_FILE = Param("report_file", "", "write the end-of-run figures here as JSON ('' : none)")
LOOP_PARAMETERS = (
    Param("executor", "events", "events (C++ EventsExecutor) or single_threaded (rclpy's "
          "default)", choices=EXECUTORS),
    Param("cpu", -1, "pin the process to this CPU (-1: no pinning)", (-1, 1023)),
    REALTIME_PRIORITY,
    REPORT_FILE,
)


def declare_loop_parameters(node) -> LoopOptions:
    """
    Return the read-only parameters both loop nodes share: executor, CPU, priority, report.

    Applies them at once: the scheduling, and the executor run_node spins the node with.
    """
    values = declare_table(node, LOOP_PARAMETERS)
    check_report_file(values["report_file"])
    apply_scheduling_or_warn(node, values["cpu"], values["realtime_priority"])
    node.executor_kind = values["executor"]
    return LoopOptions(values["executor"], values["report_file"])


def apply_scheduling_or_warn(node, cpu: int, priority: int) -> None:
    """apply_scheduling; where the user may not raise the priority, say so and run normally."""
    try:
        apply_scheduling(cpu, priority)
    except PermissionError:
        node.get_logger().warn(f"realtime_priority {priority}: not permitted for this user "
                               "(needs root or CAP_SYS_NICE / rtprio limits); normal scheduling")


def steady_timer(node, period: float, callback):
    """
    Return a timer on the steady clock.

    The nodes' own timers measure wall time, so they run under use_sim_time too (on the ROS clock,
    a plant's timers would wait for the /clock that only the running plant publishes, and never
    start it).
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def diagnostic_status(node, task: str, level: bytes, message: str,
                      values: dict) -> DiagnosticStatus:
    """
    Return a status named "<node>: <task>" after the node's own name, with its namespace.

    With the namespace ("axis1/plant_node: loop"), the loops of several namespaces stay apart on
    /diagnostics.
    """
    def text(value):
        return f"{value:.6g}" if isinstance(value, float) else str(value)
    return DiagnosticStatus(name=f"{node.get_fully_qualified_name().lstrip('/')}: {task}",
                            hardware_id=JOINT_NAME, level=level, message=message,
                            values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])


def check_report_file(path: str) -> None:
    """
    Refuse at start, not after the run, a report file that could not be written.

    Its folder not creatable or not writable (e.g. under a regular file, or in /proc), or a folder
    itself.
    """
    if not path:
        return
    try:
        ensure_writable(path)
    except OSError as error:
        raise ValueError(
            f"report_file {path}: cannot be written ({error.strerror or error})") from None


def write_report(path: str, report: dict) -> None:
    """
    Return the node's end-of-run figures as JSON (with its CPU seconds).

    For the main command's summary and the benchmark.
    """
    if path:
        wall = time.monotonic() - _PROCESS_START
        report = dict(report, cpu_seconds=time.process_time(), wall_seconds=wall,
                      cpu_percent=100.0 * time.process_time() / wall)
        Path(path).write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
