"""The ament_pep257 check (docstrings, ament convention) of a ROS 2 ament_python package."""
from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = ["svm_friction_ros", "launch", "test", "bench", "setup.py"]


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(REPO / path) for path in PATHS])
    assert rc == 0, "Found code style errors / warnings"
