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


def test_summary_warns_when_a_realtime_run_was_not_the_loop_the_paper_assumes(capsys):
    from svm_friction_ros.launch import loop_warnings, print_summary

    def summary(clock_mode, fresh, watchdog_samples):
        return {"system": 1, "clock_mode": clock_mode, "duration": 3.0, "out": "out",
                "plant_node": {"samples_integrated": 3000, "fresh_command_fraction": fresh,
                               "watchdog_samples": watchdog_samples},
                "controller_node": {"rms_position_error": 0.05}}

    assert loop_warnings(summary("realtime", 0.972, 20)) == []        # a make demo run
    assert loop_warnings(summary("lockstep", 0.0, 3000)) == []        # no wall clock to miss
    late = loop_warnings(summary("realtime", 0.007468, 2885))         # the diverged run, measured
    assert len(late) == 2
    assert "0.7% of the samples had a fresh command" in late[0] and "lockstep" in late[0]
    assert "96.2% of the samples ran under the watchdog" in late[1]
    print_summary(summary("realtime", 0.5, 0))
    assert "warning: only 50.0% of the samples had a fresh command" in capsys.readouterr().out
