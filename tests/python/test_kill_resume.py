"""The kill/resume fault test, short: one SIGKILL of a training run, one of a dataset dump.

`scripts/kill_resume.py` (the full version is `make kill-test`) kills each run at a seeded
random point, resumes it, and compares the result with an uninterrupted run bit for bit.
This runs it with one kill per experiment and checks its report: the script's exit status
alone would not show that a kill landed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from needs import need

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"


def test_one_kill_each_of_training_and_dump_resumes_bit_for_bit(tmp_path: Path) -> None:
    need(BINARY.exists(), f"{BINARY} not built (make py-test builds it)")
    report = tmp_path / "report.json"
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "kill_resume.py"), "--kills", "1", "--dump-rounds", "1",
         "--updates", "20", "--work", str(tmp_path / "work"), "--report", str(report)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    results = {r["name"]: r for r in json.loads(report.read_text())}
    assert set(results) == {"train", "dump"}
    train, dump = results["train"], results["dump"]
    assert train["passed"] and dump["passed"], (train.get("problems"), dump.get("problems"))

    # Training: the kill landed after a checkpoint, the restart resumed from it, and the
    # result equals the uninterrupted run in every weight, optimizer leaf and metric row.
    [trial] = train["trials"]
    assert trial["killed"] and trial["rc"] == -9
    assert trial["from"] == "first checkpoint"
    assert 1 <= trial["checkpoint_update_after"] < 20
    assert train["resumes_from_checkpoint"] == 1
    assert train["uninterrupted_runs_bit_identical"]
    res = train["resumed_vs_reference"]
    assert (res["final_update"], res["summary_updates"]) == (20, 20)
    assert res["param_tensors_differing"] == res["optimizer_leaves_differing"] == res["metric_values_differing"] == 0

    # Dump: the kill landed, and the resumed dump equals the uninterrupted one.
    [round_] = dump["rounds"]
    [kill] = round_["trials"]
    assert kill["killed"] and kill["rc"] == -9
    assert len(dump["shards"]) == 4
