"""The ament_flake8 check of a ROS 2 ament_python package, over this package's Python files."""
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = ["svm_friction_ros", "launch", "test", "bench", "setup.py"]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    # setup.cfg holds ament_flake8's configuration plus the project's quote style
    rc, errors = main_with_errors(
        argv=["--config", str(REPO / "setup.cfg"), *(str(REPO / path) for path in PATHS)])
    assert rc == 0, \
        "Found %d code style errors / warnings:\n" % len(errors) + \
        "\n".join(errors)
