"""The README's main job, short: PD run recorded, trainer on that bag, PD + SVM recorded, the
system-1 model reused on system 2, the report from the four bags — all as real processes."""
import subprocess
import sys
from pathlib import Path

from ros_harness import free_domain_id, isolated_ros_env

from svm_friction_ros.bag.reader import BagReader
from svm_friction_ros.metrics import read_metrics_csv
from svm_friction_ros.svr import SplineSVR

RUNS = ("system1_pd", "system1_pd_svm", "system2_pd", "system2_pd_svm")


def test_short_pipeline_records_trains_compensates_and_reports(tmp_path):
    domain = free_domain_id()
    done = subprocess.run(
        [str(Path(sys.executable).parent / "svm_friction_pipeline"), "--duration", "4",
         "--clock-mode", "lockstep", "--out", str(tmp_path), "--domain-id", str(domain)],
        env=isolated_ros_env(domain), capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for run in RUNS:  # nothing lost: states 0..4000, and one answer to each
        with BagReader(tmp_path / run / "bag") as bag:
            for topic in ("/servo/state", "/servo/friction", "/servo/command", "/controller/error"):
                assert bag.topics[topic].message_count == 4001, (run, topic)
    SplineSVR.load(tmp_path / "system1_model.json")
    rms = {row.run: row.rms_position_error for row in read_metrics_csv(tmp_path / "report" / "metrics.csv")}
    assert set(rms) == set(RUNS)
    assert rms["system1_pd_svm"] <= 0.1 * rms["system1_pd"]
    assert rms["system2_pd_svm"] <= 0.5 * rms["system2_pd"]
    assert (tmp_path / "report" / "position_error_comparison.png").stat().st_size > 10_000
