"""The main command starts the graph as processes, stops it and prints the run's summary."""
import json
import subprocess
import sys

from ros_harness import free_domain_id


def test_main_command_runs_the_loop_and_prints_the_summary(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "svm_friction_ros.launch", "--system", "2", "--duration", "2",
         "--clock-mode", "lockstep", "--domain-id", str(free_domain_id()), "--out", str(out)],
        capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "RMS position error" in result.stdout and "samples integrated" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant_node"]["samples_integrated"] == 2000
    assert summary["controller_node"]["commands_published"] >= 2000
    assert 0.0 < summary["controller_node"]["rms_position_error"] < 0.5
    assert summary["plant_node"]["lockstep_timeouts"] == 0
