"""One writer per output: two dumps into one directory, two training runs under one name,
two evaluations into one `--out`. The second writer fails at once, naming the directory and
the process that holds it; the first is unharmed; a SIGKILLed writer leaves no stale lock."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from needs import need

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

from circumspect_train import output_lock  # noqa: E402
from circumspect_train.evaluate import main as eval_main  # noqa: E402

DUMP = ["dump", "--setup", "plain", "--resolution", "64", "--scenes", "96", "--shard-size", "6", "--seed", "3"]
TINY_TRAIN = [
    "--resolution", "32", "--num-envs", "2", "--steps", "3", "--threads", "1", "--no-progress",
    "--cnn-channels", "4", "4", "8", "8", "8", "--lstm-hidden", "16", "--fc-width", "16", "--embedding", "16",
    "--head-hidden", "16", "--decoder-hidden", "16", "--seed", "5", "--checkpoint-every", "1",
]  # fmt: skip


def holds_lock(pid: int, path: Path) -> bool:
    """Whether process `pid` holds a flock on `path` (from /proc/locks)."""
    if not path.exists():
        return False
    inode = str(path.stat().st_ino)
    for line in Path("/proc/locks").read_text().splitlines():
        f = line.split()
        if len(f) > 5 and f[1] == "FLOCK" and f[4] == str(pid) and f[5].rsplit(":", 1)[-1] == inode:
            return True
    return False


def wait_for_lock(proc: subprocess.Popen[str], path: Path, timeout: float = 60) -> None:
    t0 = time.monotonic()
    while not holds_lock(proc.pid, path):
        assert proc.poll() is None, f"exited {proc.returncode} before taking the lock: {proc.communicate()}"
        assert time.monotonic() - t0 < timeout, "never took the lock"
        time.sleep(0.005)


def digests(d: Path) -> dict[str, str]:
    """sha256 of every data file (shards and manifest; not the empty lock file)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.name != ".dump.lock"}


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    need(BINARY.exists(), f"{BINARY} not built (make py-test builds it)")
    out = tmp_path_factory.mktemp("undisturbed")
    done = subprocess.run([str(BINARY), *DUMP, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return digests(out)


def test_a_second_dump_into_the_same_directory_is_refused_and_the_first_is_unharmed(
    tmp_path: Path, undisturbed: dict[str, str]
) -> None:
    out = tmp_path / "ds"
    first = subprocess.Popen([str(BINARY), *DUMP, "--out", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)  # fmt: skip
    wait_for_lock(first, out / ".dump.lock")
    second = subprocess.run([str(BINARY), *DUMP, "--out", str(out)], capture_output=True, text=True, timeout=60)
    still_running = first.poll() is None
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert still_running, "the first dump finished before the second was refused: the test raced nothing"
    assert second.returncode == 2
    assert f"--out {out}: another `circumspect dump` (process {first.pid}) is writing" in second.stderr
    assert digests(out) == undisturbed


def test_a_dump_killed_while_another_waits_releases_the_lock_and_resumes(
    tmp_path: Path, undisturbed: dict[str, str]
) -> None:
    out = tmp_path / "ds"
    first = subprocess.Popen([str(BINARY), *DUMP, "--out", str(out)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)  # fmt: skip
    wait_for_lock(first, out / ".dump.lock")  # type: ignore[arg-type]
    refused = subprocess.run([str(BINARY), *DUMP, "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "is writing to this directory" in refused.stderr
    t0 = time.monotonic()
    while not (out / "shard-00001.mcap").exists():  # into the dump's shards: 2 of 16 written
        assert first.poll() is None and time.monotonic() - t0 < 120
        time.sleep(0.002)
    first.send_signal(signal.SIGKILL)
    assert first.wait() == -signal.SIGKILL
    resumed = subprocess.run([str(BINARY), *DUMP, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert digests(out) == undisturbed


def train_cmd(runs: Path, updates: int) -> list[str]:
    return [sys.executable, "-m", "circumspect_train.train", "--runs-dir", str(runs), "--run-name", "shared",
            "--updates", str(updates), *TINY_TRAIN]  # fmt: skip


def test_a_second_training_run_under_the_same_name_is_refused_and_the_first_is_unharmed(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(TRAIN_SRC), os.environ.get("PYTHONPATH")]))}
    reference = subprocess.run(train_cmd(tmp_path / "reference", 40), capture_output=True, text=True, env=env,
                               timeout=600)  # fmt: skip
    assert reference.returncode == 0, reference.stderr
    runs = tmp_path / "runs"
    first = subprocess.Popen(train_cmd(runs, 40), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    wait_for_lock(first, runs / "shared" / ".lock", timeout=120)
    second = subprocess.run(train_cmd(runs, 40), capture_output=True, text=True, env=env, timeout=600)
    still_running = first.poll() is None
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    assert still_running, "the first run finished before the second was refused"
    assert second.returncode == 2
    assert f"{runs / 'shared'}: another circumspect-train run (process {first.pid}) is writing" in second.stderr
    # Unharmed: the first run's metrics and weights are those of an undisturbed run.
    ref_dir, run_dir = tmp_path / "reference" / "shared", runs / "shared"
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    ref_rows = [json.loads(line) for line in (ref_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, 41))
    assert [r["losses/supervised"] for r in rows] == [r["losses/supervised"] for r in ref_rows]
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 1

    # An evaluation into an --out that another process writes to is refused before any work.
    out = tmp_path / "eval"
    with output_lock.exclusive(out, "test"), pytest.raises(SystemExit) as exit_:
        eval_main(["--checkpoint", str(run_dir / "checkpoint.pt"), "--out", str(out), "--episodes", "2"])
    assert exit_.value.code == 2
    assert not (out / "eval.json").exists()


def test_the_lock_error_names_the_directory_and_the_holder(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]);"
         "from circumspect_train import output_lock; from pathlib import Path;"
         "cm = output_lock.exclusive(Path(sys.argv[2]), 'x'); cm.__enter__();"
         "print('held', flush=True); time.sleep(60)",
         str(TRAIN_SRC), str(tmp_path)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(output_lock.OutputInUseError, match=rf"another evaluation \(process {holder.pid}\)"):
            with output_lock.exclusive(tmp_path, "evaluation"):
                pass
    finally:
        holder.kill()
        holder.communicate()
    with output_lock.exclusive(tmp_path, "evaluation"):  # released by the OS with the process
        pass


def _job_where(item: int) -> tuple[int, int | None, int]:
    """A job for run_jobs: which process and progress line ran it, and its result."""
    from circumspect_train import jobs

    time.sleep(0.2)  # long enough that the second worker takes the second job
    return os.getpid(), jobs._slot, item * item


def _job_failing(item: str) -> str:
    """Job "fail" raises at once; any other waits, then leaves a file named after it."""
    if item == "fail":
        raise ValueError("this job failed")
    time.sleep(1.0)
    Path(item).write_text("done")
    return item


def test_run_jobs_runs_jobs_in_their_own_processes_in_order_and_raises_once_all_ended(tmp_path: Path) -> None:
    from circumspect_train.jobs import run_jobs

    ran = run_jobs(_job_where, [1, 2, 3, 4], jobs=2)
    assert [r[2] for r in ran] == [1, 4, 9, 16]  # the items' order, whichever finished first
    pids = {r[0] for r in ran}
    assert len(pids) == 2 and os.getpid() not in pids
    assert {r[1] for r in ran} == {0, 1}  # each worker draws its bars on a line of its own
    here = run_jobs(_job_where, [1, 2], jobs=1)
    assert [(r[0], r[1], r[2]) for r in here] == [(os.getpid(), None, 1), (os.getpid(), None, 4)]
    other = tmp_path / "other-job"
    with pytest.raises(ValueError, match="this job failed"):
        run_jobs(_job_failing, ["fail", str(other)], jobs=2)
    assert other.read_text() == "done"  # the other job was not cut short


PARENT_OF_A_LOCKING_JOB = """
import sys, time
from pathlib import Path
sys.path.insert(0, {src!r})
from circumspect_train import output_lock
from circumspect_train.jobs import run_jobs


def hold(directory: str) -> None:
    with output_lock.exclusive(Path(directory), "training run"):
        time.sleep(600)


if __name__ == "__main__":
    run_jobs(hold, [{a!r}, {b!r}], jobs=2)
"""


def test_a_worker_whose_parent_was_killed_ends_and_frees_its_run_directory(tmp_path: Path) -> None:
    """``kill -9`` of the demo's or the experiment's process alone (not its process group)
    must not leave its workers training on and holding their run directories' locks, which
    would refuse the ``--resume`` that follows."""
    dirs = [tmp_path / "a", tmp_path / "b"]
    script = tmp_path / "parent.py"
    script.write_text(PARENT_OF_A_LOCKING_JOB.format(src=str(TRAIN_SRC), a=str(dirs[0]), b=str(dirs[1])))
    parent = subprocess.Popen([sys.executable, str(script)])
    workers: list[int | None] = []
    try:
        deadline = time.monotonic() + 120
        while not all(holder(d) for d in dirs):  # both workers hold their locks
            assert parent.poll() is None and time.monotonic() < deadline, "the workers never took their locks"
            time.sleep(0.1)
        workers = [holder(d) for d in dirs]
        assert parent.pid not in workers
        parent.send_signal(signal.SIGKILL)
        assert parent.wait() == -signal.SIGKILL
        deadline = time.monotonic() + 60
        while any(holder(d) for d in dirs):
            assert time.monotonic() < deadline, f"workers {workers} still hold their locks after their parent died"
            time.sleep(0.1)
        for d in dirs:  # the directories are free for the next run at once
            with output_lock.exclusive(d, "training run"):
                pass
    finally:
        parent.kill()
        parent.wait()
        for pid in workers:  # left behind only if the test failed
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def holder(directory: Path) -> int | None:
    """The process holding ``directory``'s output lock, if any."""
    path = directory / output_lock.LOCK_FILE
    return output_lock._holder(path.stat().st_ino) if path.exists() else None
