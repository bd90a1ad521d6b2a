"""Shared fixtures: an isolated ROS graph per test whose processes are always cleaned up."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ros_harness import RosGraph, RosProbe  # noqa: E402


@pytest.fixture
def ros_graph(tmp_path):
    graph = RosGraph(tmp_path)
    yield graph
    graph.close()


@pytest.fixture
def ros_probe(ros_graph):
    probe = RosProbe(ros_graph)
    yield probe
    probe.close()
