"""The paper reproduced end to end through the command line: acceptance ratios, files, bounds."""
import numpy as np
import pytest

from svm_friction_ros.metrics import read_metrics_csv
from svm_friction_ros.reproduce import main
from svm_friction_ros.simulation import Trajectory
from svm_friction_ros.stability import stability_report
from svm_friction_ros.svr import SplineSVR

DURATION = 20.0          # the paper's full run: about 10 s for all four runs and the fit
WINDOW = (2.0, DURATION)
RUNS = ("system1_pd", "system1_pd_svm", "system2_pd", "system2_pd_svm")
MASS = {"system1": 0.0022, "system2": 0.0026}
FIGURES = [f"fig{n:02d}_" for n in range(1, 13)]


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction")
    exit_code = main(["--out", str(out), "--duration", str(DURATION)])
    return out, exit_code


def _rms(trajectory, signal):
    inside = (trajectory.t >= WINDOW[0]) & (trajectory.t <= WINDOW[1])
    return float(np.sqrt(np.mean(getattr(trajectory, signal)[inside] ** 2)))


def test_pd_svm_beats_pd_as_the_paper_claims(reproduction):
    out, exit_code = reproduction
    runs = {name: Trajectory.load(out / f"{name}.npz") for name in RUNS}
    ratio1 = _rms(runs["system1_pd_svm"], "position_error") / _rms(runs["system1_pd"],
                                                                   "position_error")
    ratio2 = _rms(runs["system2_pd_svm"], "position_error") / _rms(runs["system2_pd"],
                                                                   "position_error")
    assert ratio1 <= 0.1, f"system 1: PD + SVM / PD RMS e = {ratio1:.3f}"
    assert ratio2 <= 0.5, f"system 2 (system 1 model): PD + SVM / PD RMS e = {ratio2:.3f}"
    assert exit_code == 0


def test_metrics_table_matches_the_trajectories(reproduction):
    out, _ = reproduction
    rows = {row.run: row for row in read_metrics_csv(out / "metrics.csv")}
    assert set(rows) == set(RUNS)
    markdown = (out / "metrics.md").read_text()
    for name in RUNS:
        trajectory = Trajectory.load(out / f"{name}.npz")
        inside = (trajectory.t >= WINDOW[0]) & (trajectory.t <= WINDOW[1])
        row = rows[name]
        assert row.rms_position_error == pytest.approx(_rms(trajectory, "position_error"),
                                                       rel=1e-12)
        assert row.rms_velocity_error == pytest.approx(_rms(trajectory, "velocity_error"),
                                                       rel=1e-12)
        assert row.max_position_error == np.abs(trajectory.position_error[inside]).max()
        assert row.max_velocity_error == np.abs(trajectory.velocity_error[inside]).max()
        assert row.peak_torque == np.abs(trajectory.torque[inside]).max()
        assert f"| {name} | {row.rms_position_error:.4g} |" in markdown


def test_model_file_is_the_one_the_svm_runs_used(reproduction):
    out, _ = reproduction
    model = SplineSVR.load(out / "system1_svr_model.json")
    for name in ("system1_pd_svm", "system2_pd_svm"):
        run = Trajectory.load(out / f"{name}.npz")
        np.testing.assert_allclose(model.predict(run.compensation_velocity[::50]),
                                   run.friction_estimate[::50], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(run.compensation_velocity, run.measured_velocity)
    for name in ("system1_pd", "system2_pd"):
        assert not np.any(Trajectory.load(out / f"{name}.npz").friction_estimate)


def test_all_paper_figures_are_written_as_png(reproduction):
    out, _ = reproduction
    for prefix in FIGURES:
        (figure,) = out.glob(f"{prefix}*.png")
        data = figure.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, figure.name


@pytest.mark.parametrize("name", RUNS)
def test_closed_loop_error_respects_theorem_1_bound(reproduction, name):
    """
    (29), corrected, with ε the modelling error that actually held on the run (15).

    f̂ = 0 for PD alone, and near ẋ = 0 no smooth f̂ meets the paper's ε = 1e-4, so ε = max |f̂ −
    f|.
    """
    out, _ = reproduction
    run = Trajectory.load(out / f"{name}.npz")
    epsilon = float(np.max(np.abs(run.friction_estimate - run.friction)))
    report = stability_report(MASS[name[:7]], epsilon, 1.0, 5.0, 1.0)
    assert report.stable
    norm = np.hypot(run.position_error, run.velocity_error)
    bound = np.array([report.error_bound(t, run.position_error[0], run.velocity_error[0])
                      for t in run.t])
    assert np.all(norm <= bound)
    settled = run.t >= 2.0
    assert np.all(norm[settled] <= report.ultimate_bound)
    # where (15) holds with the paper's ε the error also lies inside that (smaller) bound
    paper = stability_report(MASS[name[:7]], 1e-4, 1.0, 5.0, 1.0)
    holds = settled & (np.abs(run.friction_estimate - run.friction) <= 1e-4)
    assert np.all(norm[holds] <= paper.ultimate_bound)
