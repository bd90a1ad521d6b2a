"""The offline comparison of the compensators through its command line: table, files, ranking."""
import pytest

from svm_friction_ros.compare import main, read_csv
from svm_friction_ros.compensators import load_compensator

DURATION = 8.0     # window [2, 8] s: two velocity reversals in it
COMPENSATORS = ("pd", "pid", "coulomb_viscous", "stribeck", "lugre_observer", "svm")


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp("comparison")
    assert main(["--out", str(out), "--duration", str(DURATION)]) == 0
    return out


def test_table_has_every_compensator_on_both_systems(comparison):
    rows = read_csv(comparison / "comparison.csv")
    assert [(r.system, r.compensator) for r in rows] == \
        [(s, c) for s in ("system1", "system2") for c in COMPENSATORS]
    markdown = (comparison / "comparison.md").read_text()
    assert "Window t ∈ [2, 8] s" in markdown
    assert markdown.count("| system1 |") == markdown.count("| system2 |") == len(COMPENSATORS)
    for row in rows:
        assert row.rms_torque <= row.peak_torque
        assert row.rms_position_error <= row.max_position_error
    for name in COMPENSATORS:
        assert load_compensator(comparison / f"system1_{name}.json") is not None
    for system in ("system1", "system2"):
        for figure in ("position_errors", "friction_estimates"):
            assert (comparison / f"{system}_{figure}.png").stat().st_size > 0


def test_svm_and_model_based_compensators_beat_pd_on_system1(comparison):
    rms = {r.compensator: r.rms_position_error for r in read_csv(comparison / "comparison.csv")
           if r.system == "system1"}
    for name in ("svm", "coulomb_viscous", "stribeck", "lugre_observer"):
        assert rms[name] < 0.5 * rms["pd"], (name, rms)
