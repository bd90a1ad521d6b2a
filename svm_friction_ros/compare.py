"""
PD + SVM against the compensators an engineer would try first, offline, on the paper's systems.

Every compensator is identified from the same data: the (true velocity, true friction) pairs of
system 1's PD run, as ``reproduce`` trains the SVR on them. Each then runs on system 1 and, with
the system 1 model unchanged, on system 2 (the paper's set-up: x_d = sin t from rest, kp = 5,
kd = 1, 1 ms samples, ideal sensors). Metrics over t ∈ [2, 20] s.
``python -m svm_friction_ros.compare --out out/comparison`` (``make compare``).
"""
from __future__ import annotations

import argparse
import csv
from dataclasses import astuple, dataclass, fields
from pathlib import Path
import sys
import time

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

from .compensators import build_controller, IntegralAction, NoCompensation, save_compensator
from .identification import pairs_from_friction
from .metrics import compute_metrics, DEFAULT_WINDOW
from .plant import ServoPlant
from .reference import SineReference
from .reproduce import fit_friction_model, PAPER_KD, PAPER_KP, run_experiment, SAMPLE_PERIOD, \
    SYSTEMS
from .simulation import simulate, Trajectory
from .training import identify_laws

# The PID's integral clamp: |ki·I| ≤ this, a torque limit above the largest friction of either
# system (0.6 N·m), so it bounds windup without limiting the compensation.
PID_INTEGRAL_LIMIT = 1.0
LABELS = {"pd": "PD", "pid": "PID", "coulomb_viscous": "PD + Coulomb-viscous",
          "stribeck": "PD + Stribeck map", "lugre_observer": "PD + LuGre observer",
          "svm": "PD + SVM"}


@dataclass(frozen=True)
class ComparisonRow:
    system: str
    compensator: str
    rms_position_error: float   # rad
    max_position_error: float   # rad
    rms_velocity_error: float   # rad/s
    peak_torque: float          # N·m, largest |u| in the window
    rms_torque: float           # N·m
    rms_ratio_to_pd: float      # RMS e over that of PD alone on the same system


TITLES = ("system", "compensator", "RMS e [rad]", "max |e| [rad]", "RMS ė [rad/s]",
          "peak |u| [N·m]", "RMS u [N·m]", "RMS e / PD")


@dataclass
class Comparison:
    compensators: dict        # name → identified object
    trajectories: dict        # (system, name) → Trajectory
    rows: list
    identification_pairs: int

    def row(self, system: str, name: str) -> ComparisonRow:
        return next(r for r in self.rows if r.system == system and r.compensator == name)


def identify(trajectory: Trajectory) -> dict:
    """Return every compensator identified from one PD run's (true velocity, friction) pairs."""
    pairs = pairs_from_friction(trajectory.velocity, trajectory.friction)
    svm, _ = fit_friction_model(trajectory)
    return {"pd": NoCompensation(),
            "pid": IntegralAction(IntegralAction.ki_for_pd(PAPER_KP, PAPER_KD),
                                  PID_INTEGRAL_LIMIT),
            **identify_laws(pairs.velocity, pairs.friction, SAMPLE_PERIOD), "svm": svm}


def run(system: str, compensator, duration: float) -> Trajectory:
    """One closed-loop run of the paper's set-up on ``system`` with ``compensator``."""
    description, mass, friction = SYSTEMS[system]
    plant = ServoPlant(mass, friction(), sample_period=SAMPLE_PERIOD)
    controller = build_controller(compensator, PAPER_KP, PAPER_KD, SineReference())
    return simulate(plant, controller, duration,
                    metadata={"system": system, "friction": description, "mass": mass,
                              "controller": type(controller).__name__, "kp": PAPER_KP,
                              "kd": PAPER_KD})


def compare(duration: float = 20.0, window=DEFAULT_WINDOW) -> Comparison:
    identification_run = run_experiment("system1", None, duration)
    compensators = identify(identification_run)
    pairs = len(pairs_from_friction(identification_run.velocity, identification_run.friction))
    trajectories, rows = {}, []
    for system in SYSTEMS:
        for name, compensator in compensators.items():
            trajectory = run(system, compensator, duration)
            trajectories[system, name] = trajectory
            metrics = compute_metrics(trajectory, f"{system}_{name}", window)
            inside = (trajectory.t >= window[0]) & (trajectory.t <= window[1])
            rms_torque = float(np.sqrt(np.mean(trajectory.torque[inside] ** 2)))
            rows.append([system, name, metrics.rms_position_error, metrics.max_position_error,
                         metrics.rms_velocity_error, metrics.peak_torque, rms_torque])
    pd_rms = {row[0]: row[2] for row in rows if row[1] == "pd"}
    rows = [ComparisonRow(*row, row[2] / pd_rms[row[0]]) for row in rows]
    return Comparison(compensators, trajectories, rows, pairs)


def markdown(rows, window=DEFAULT_WINDOW) -> str:
    """Return the GitHub markdown table, one line per system and compensator."""
    lines = [f"Window t ∈ [{window[0]:g}, {window[1]:g}] s; every model from system 1's PD run.",
             "", "| " + " | ".join(t.replace("|", "\\|") for t in TITLES) + " |",
             "|" + "|".join(["---", "---"] + ["---:"] * (len(TITLES) - 2)) + "|"]
    for row in rows:
        values = astuple(row)
        lines.append("| " + " | ".join([values[0], LABELS.get(values[1], values[1])]
                                       + [f"{v:.4g}" for v in values[2:]]) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path, rows) -> Path:
    """Full-precision CSV, header = the ComparisonRow field names (SI units)."""
    path = Path(path)
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow([f.name for f in fields(ComparisonRow)])
        writer.writerows(list(astuple(row)[:2]) + [repr(v) for v in astuple(row)[2:]]
                         for row in rows)
    return path


def read_csv(path) -> list[ComparisonRow]:
    with Path(path).open(newline="") as stream:
        return [ComparisonRow(row["system"], row["compensator"],
                              *(float(row[f.name]) for f in fields(ComparisonRow)[2:]))
                for row in csv.DictReader(stream)]


def _panels(count: int):
    figure = Figure(figsize=(7.5, 1.5 * count + 0.8), layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.subplots(count, 1, sharex=True, squeeze=False)[:, 0]


def plot_errors(result: Comparison, system: str, path) -> Path:
    """Plot the position error of every compensator on ``system``, one panel each."""
    names = list(result.compensators)
    figure, axes = _panels(len(names))
    for axis, name in zip(axes, names):
        trajectory = result.trajectories[system, name]
        axis.plot(trajectory.t, trajectory.position_error, lw=0.8, color="tab:red")
        axis.set_ylabel("e [rad]")
        axis.set_title(LABELS[name], fontsize=9, loc="left")
        axis.grid(True, alpha=0.3)
    axes[0].figure.suptitle(f"Position error on {system} (models from system1)")
    axes[-1].set_xlabel("t [s]")
    return _save(figure, path)


def plot_friction_estimates(result: Comparison, system: str, path) -> Path:
    """Plot each compensator's f̂ against the true friction over time (PD alone left out)."""
    names = [name for name in result.compensators if name != "pd"]
    figure, axes = _panels(len(names))
    for axis, name in zip(axes, names):
        trajectory = result.trajectories[system, name]
        axis.plot(trajectory.t, trajectory.friction, lw=0.8, color="k", label="true f")
        axis.plot(trajectory.t, trajectory.friction_estimate, "--", lw=0.8, color="tab:blue",
                  label="−ki·I" if name == "pid" else "f̂")
        axis.set_ylabel("[N·m]")
        axis.set_title(LABELS[name], fontsize=9, loc="left")
        axis.legend(loc="upper right", fontsize=7)
        axis.grid(True, alpha=0.3)
    axes[0].figure.suptitle(f"Friction estimate against truth on {system}")
    axes[-1].set_xlabel("t [s]")
    return _save(figure, path)


def _save(figure, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    return path


def write_outputs(result: Comparison, out: Path, window=DEFAULT_WINDOW) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"table_md": out / "comparison.md", "table_csv": out / "comparison.csv"}
    paths["table_md"].write_text(markdown(result.rows, window))
    write_csv(paths["table_csv"], result.rows)
    training = {"source": "system1 PD run, (true velocity, true friction) pairs",
                "pairs": result.identification_pairs}
    for name, compensator in result.compensators.items():
        paths[f"model_{name}"] = save_compensator(compensator, out / f"system1_{name}.json",
                                                  overwrite=True, training=training)
    for system in SYSTEMS:
        paths[f"{system}_errors"] = plot_errors(result, system,
                                                out / f"{system}_position_errors.png")
        paths[f"{system}_friction"] = plot_friction_estimates(
            result, system, out / f"{system}_friction_estimates.png")
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/comparison"),
                        help="folder for the table (markdown, CSV), figures and model files")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    args = parser.parse_args(argv)
    if not args.duration > DEFAULT_WINDOW[0]:
        parser.error(f"--duration must exceed {DEFAULT_WINDOW[0]:g} s (the window's start)")
    window = (DEFAULT_WINDOW[0], min(DEFAULT_WINDOW[1], args.duration))
    started = time.perf_counter()
    result = compare(args.duration, window)
    paths = write_outputs(result, args.out, window)
    print(markdown(result.rows, window))
    print(f"identified on {result.identification_pairs} pairs; wrote {len(paths)} files to "
          f"{args.out} in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
