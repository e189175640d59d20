#!/usr/bin/env python3
"""Kill/resume fault test (the rule "an interrupted dump or training run resumes
where it stopped").

Two experiments, each seeded (``--seed``) so that the kill points are reproducible:

train
    A tiny ``circumspect-train`` run (small CNN, 2 envs, 3 frames, checkpoint every update)
    is run uninterrupted twice (reference A and B, which must be bit-identical). Then the
    same run is started, SIGKILLed after a random delay, restarted with ``--resume`` (or
    fresh, if it died before its first checkpoint), killed again, ... ``--kills`` times, and
    finally run to completion. The resumed run must reach the same final update count, and
    its final weights, optimizer state and per-update loss metrics must equal A's bit for
    bit. At least one kill must land after a checkpoint, so that a run resumes from one.

dump
    ``circumspect dump --setup plain --scenes 20 --shard-size 5 --seed 1`` into a reference
    directory, uninterrupted. Then ``--dump-rounds`` times into a fresh directory: SIGKILLed
    after a random delay (within one uninterrupted dump's time), re-run and killed again,
    ``--kills`` times, then re-run to completion. Each round's manifest (every shard's file,
    scene range, size and SHA-256) must equal the reference's, each shard file's SHA-256 must
    match its entry, no ``.partial``/``.tmp`` file or unlisted shard may be left behind, and
    one more run over the complete dump must change no file. A binary without the ``dump`` subcommand is a failure.

Every planned kill must land while its process still runs: a kill that would come after
the process has ended is a failed trial, and the trial is rerun from the same state with
its delay window halved (at most 6 attempts, then the script fails).

Exit status: 0 when every experiment that ran passed, 1 on any mismatch or failure.
Run via ``make kill-test`` or ``python scripts/kill_resume.py --help``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent

sys.path.insert(0, str(REPO / "python" / "train"))
from circumspect_train.train import TIMING_METRICS  # noqa: E402  (the training package's own list)


def log(msg: str) -> None:
    print(f"[kill_resume {time.strftime('%H:%M:%S')}] {msg}", flush=True)


class Failure(Exception):
    """A mismatch or an unexpected failure; the script exits 1."""


# --- running and killing -------------------------------------------------------------------


def run_to_end(cmd: list[str], logfile: Path, timeout: float, watch: Path | None = None) -> tuple[float, float]:
    """Run ``cmd`` to completion (its output appended to ``logfile``).

    Returns (wall seconds, seconds until ``watch`` first existed, or the wall time).
    """
    t0 = time.monotonic()
    first = None
    with logfile.open("ab") as out:
        out.write(f"\n$ {' '.join(cmd)}\n".encode())
        out.flush()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
        while proc.poll() is None:
            if first is None and watch is not None and watch.exists():
                first = time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                raise Failure(f"timed out after {timeout:.0f}s: {' '.join(cmd)} (log: {logfile})")
            time.sleep(0.05)
    dt = time.monotonic() - t0
    if proc.returncode != 0:
        raise Failure(f"exit {proc.returncode} after {dt:.1f}s: {' '.join(cmd)} (log: {logfile})")
    return dt, dt if first is None else first


def run_and_kill(cmd: list[str], logfile: Path, delay: float, armed_by: Path | None = None) -> tuple[bool, int]:
    """Start ``cmd``, SIGKILL its process group ``delay`` seconds later unless it exits first.

    With ``armed_by``, the delay counts from the moment that file is (re)written by this
    process (its mtime passes the start time) instead of from the start.
    Returns (killed, returncode); killed is False when the process finished on its own.
    """
    with logfile.open("ab") as out:
        note = f" after {armed_by.name} is written" if armed_by else ""
        out.write(f"\n$ {' '.join(cmd)}   # SIGKILL {delay:.2f}s{note}\n".encode())
        out.flush()
        start_wall = time.time()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
        deadline = None if armed_by else time.monotonic() + delay
        while proc.poll() is None:
            if deadline is None:
                try:
                    if armed_by is not None and armed_by.stat().st_mtime >= start_wall:
                        deadline = time.monotonic() + delay
                except FileNotFoundError:
                    pass
            elif time.monotonic() >= deadline:
                os.killpg(proc.pid, signal.SIGKILL)
                rc = proc.wait()
                out.write(f"# killed (rc {rc})\n".encode())
                # rc 0: it exited on its own between the last poll and the signal.
                return rc != 0, rc
            time.sleep(0.01)
        return False, proc.returncode


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


MAX_ATTEMPTS = 6


def copy_dir(src: Path, dst: Path) -> None:
    """Make `dst` a copy of directory `src` (replacing it); an absent `src` leaves `dst` absent."""
    shutil.rmtree(dst, ignore_errors=True)
    if src.exists():
        shutil.copytree(src, dst)


def kill_must_land(attempt: Any, state: Path, saved: Path, what: str, logfile: Path) -> tuple[bool, int, float, int]:
    """Run `attempt(scale)` until its SIGKILL lands while the process still runs.

    A kill that comes after the process has ended tests nothing: the trial then fails, the
    state directory is put back as it was before the trial, and the trial is rerun with its
    delay window halved, up to MAX_ATTEMPTS times. Returns (killed, rc, delay, attempts).
    """
    copy_dir(state, saved)
    for n in range(MAX_ATTEMPTS):
        killed, rc, delay = attempt(0.5**n)
        if killed:
            return killed, rc, delay, n + 1
        if rc != 0:
            raise Failure(f"{what}: the run exited {rc} on its own (log: {logfile})")
        log(f"{what}: the run ended before its kill at {delay:.2f}s; rerunning the trial with a shorter delay")
        copy_dir(saved, state)
    raise Failure(f"{what}: no kill landed in {MAX_ATTEMPTS} attempts (the run is too short to kill)")


# --- training ------------------------------------------------------------------------------


def train_command(args: argparse.Namespace) -> list[str]:
    exe = shutil.which("circumspect-train", path=str(Path(sys.executable).parent)) or shutil.which("circumspect-train")
    if exe:
        return [exe]
    # Not installed as a console script: run the module from the source tree.
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO / "python/train"), os.environ.get("PYTHONPATH")]))
    return [sys.executable, "-m", "circumspect_train.train"]


def train_flags(runs_dir: Path, name: str, updates: int) -> list[str]:
    return [
        "--runs-dir", str(runs_dir),
        "--run-name", name,
        "--seed", "7",
        "--setup", "plain",
        "--min-objects", "1",
        "--max-objects", "2",
        "--resolution", "32",
        "--steps", "3",
        "--num-envs", "2",
        "--updates", str(updates),
        "--checkpoint-every", "1",
        "--cnn-channels", "4", "4", "8", "8", "8",
        "--lstm-hidden", "16",
        "--fc-width", "16",
        "--embedding", "16",
        "--head-hidden", "16",
        "--decoder-hidden", "16",
        "--eps-decay", "0.9",
        "--device", "cpu",
        "--threads", "1",
        "--no-progress",
    ]  # fmt: skip


def load_checkpoint(path: Path) -> dict[str, Any]:
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)


def tensor_diff(a: Any, b: Any, where: str, diffs: list[tuple[str, float]]) -> None:
    """Walk two nested state structures; record (where, max |a-b|) for every unequal leaf."""
    import torch

    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        if not (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)) or a.shape != b.shape:
            diffs.append((where, math.inf))
        elif not torch.equal(a, b):
            d = (a.double() - b.double()).abs().max().item() if a.is_floating_point() else math.inf
            diffs.append((where, d))
    elif isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            diffs.append((f"{where} (keys)", math.inf))
        for k in a.keys() & b.keys():
            tensor_diff(a[k], b[k], f"{where}.{k}", diffs)
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            diffs.append((f"{where} (len)", math.inf))
        for i, (x, y) in enumerate(zip(a, b, strict=False)):  # a length mismatch is recorded above
            tensor_diff(x, y, f"{where}[{i}]", diffs)
    elif isinstance(a, float) and isinstance(b, float):
        if a != b:
            diffs.append((where, abs(a - b)))
    elif a != b:
        diffs.append((where, math.inf))


def metrics_of(run_dir: Path) -> dict[int, dict[str, float]]:
    rows: dict[int, dict[str, float]] = {}
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        update = row.pop("update")
        if update in rows:
            raise Failure(f"{run_dir}/metrics.jsonl: update {update} logged twice")
        rows[update] = {k: v for k, v in row.items() if k not in TIMING_METRICS}
    return rows


def compare_runs(ref: Path, other: Path, updates: int) -> dict[str, Any]:
    """Compare two finished run directories; returns a summary (no exception on differences)."""
    ca, cb = load_checkpoint(ref / "checkpoint.pt"), load_checkpoint(other / "checkpoint.pt")
    summary_b = json.loads((other / "train_summary.json").read_text())
    param_diffs: list[tuple[str, float]] = []
    tensor_diff(ca["model"], cb["model"], "model", param_diffs)
    tensor_diff(ca.get("average"), cb.get("average"), "average", param_diffs)  # the running average of the weights
    optim_diffs: list[tuple[str, float]] = []
    tensor_diff(ca["optimizer"], cb["optimizer"], "optimizer", optim_diffs)
    ma, mb = metrics_of(ref), metrics_of(other)
    metric_diffs: list[tuple[str, float]] = []
    for u in sorted(ma.keys() | mb.keys()):
        if u not in ma or u not in mb:
            metric_diffs.append((f"update {u} (missing)", math.inf))
            continue
        tensor_diff(ma[u], mb[u], f"update {u}", metric_diffs)
    return {
        "final_update": int(cb["state"]["update"]),
        "summary_updates": int(summary_b["updates"]),
        "episodes": int(cb["state"]["episodes"]),
        "epsilon_equal": ca["state"]["epsilon"] == cb["state"]["epsilon"],
        "metric_updates": f"{min(mb, default=0)}..{max(mb, default=0)} ({len(mb)} rows)",
        "param_tensors_differing": len(param_diffs),
        "param_max_abs_diff": max((d for _, d in param_diffs), default=0.0),
        "optimizer_leaves_differing": len(optim_diffs),
        "metric_values_differing": len(metric_diffs),
        "metric_max_abs_diff": max((d for _, d in metric_diffs), default=0.0),
        "first_differences": [w for w, _ in (param_diffs + optim_diffs + metric_diffs)[:5]],
        "expected_updates": updates,
    }


def experiment_train(args: argparse.Namespace, rng: random.Random, work: Path) -> dict[str, Any]:
    runs = work / "runs"
    logfile = work / "train.log"
    base = train_command(args)
    u = args.updates
    log(f"train: reference run A ({u} updates), command: {' '.join(base)} ...")
    t_ref, t_ckpt = run_to_end(
        base + train_flags(runs, "ref_a", u), logfile, args.timeout, runs / "ref_a/checkpoint.pt"
    )
    log(f"train: reference A took {t_ref:.1f}s (first checkpoint after {t_ckpt:.1f}s); reference B ...")
    t_b, _ = run_to_end(base + train_flags(runs, "ref_b", u), logfile, args.timeout)
    ab = compare_runs(runs / "ref_a", runs / "ref_b", u)
    deterministic = (
        ab["param_tensors_differing"] == 0
        and ab["optimizer_leaves_differing"] == 0
        and (ab["metric_values_differing"] == 0)
    )
    log(f"train: reference B took {t_b:.1f}s; A vs B bit-identical: {deterministic} ({ab})")

    name = "killed"
    run_dir = runs / name
    ckpt = run_dir / "checkpoint.pt"
    kills: list[dict[str, Any]] = []
    for trial in range(args.kills):
        resume = ckpt.is_file()
        before = int(load_checkpoint(ckpt)["state"]["update"]) if resume else None
        # With more than one kill, kill 0 lands inside start-up (imports, renderer: about
        # t_ckpt), before any checkpoint exists. Every other kill lands a random delay after
        # the restarted process wrote its first checkpoint, within the time its remaining
        # updates take (per_update each), so it hits updates and checkpoint writes.
        per_update = (t_ref - t_ckpt) / u
        left = u - (before or 0) - 1
        cmd = base + train_flags(runs, name, u) + (["--resume"] if resume else [])
        in_start_up = trial == 0 and args.kills > 1
        window = 0.8 * t_ckpt if in_start_up else 0.8 * left * per_update

        def attempt(
            scale: float, cmd: list[str] = cmd, window: float = window, in_start_up: bool = in_start_up
        ) -> tuple[bool, int, float]:
            delay = rng.uniform(0.1 if in_start_up else 0.0, 1.0) * window * scale
            killed, rc = run_and_kill(cmd, logfile, delay, armed_by=None if in_start_up else ckpt)
            return killed, rc, delay

        killed, rc, delay, attempts = kill_must_land(
            attempt, run_dir, work / "snapshot", f"train kill {trial}", logfile
        )
        after = int(load_checkpoint(ckpt)["state"]["update"]) if ckpt.is_file() else None
        kills.append({"trial": trial, "delay_s": round(delay, 2), "attempts": attempts,
                      "from": "start" if in_start_up else "first checkpoint",
                      "resume": resume, "killed": killed,
                      "rc": rc, "checkpoint_update_before": before, "checkpoint_update_after": after})  # fmt: skip
        log(f"train: kill {trial}: {kills[-1]}")
        if before is not None and (after is None or after < before):
            raise Failure(f"train: checkpoint went backwards or vanished: {before} -> {after}")
    final_cmd = base + train_flags(runs, name, u) + (["--resume"] if ckpt.is_file() else [])
    final_from = int(load_checkpoint(ckpt)["state"]["update"]) if ckpt.is_file() else None
    log_start = logfile.stat().st_size
    run_to_end(final_cmd, logfile, args.timeout)
    with logfile.open("rb") as fh:
        fh.seek(log_start)
        final_log = fh.read().decode(errors="replace")
    res = compare_runs(runs / "ref_a", runs / name, u)
    log(f"train: resumed vs A: {res}")

    problems = []
    if res["final_update"] != u or res["summary_updates"] != u:
        problems.append(f"final update {res['final_update']} / summary {res['summary_updates']}, expected {u}")
    if metrics_of(runs / name).keys() != set(range(1, u + 1)):
        problems.append(f"metrics.jsonl holds updates {res['metric_updates']}, expected 1..{u}")
    if not res["epsilon_equal"]:
        problems.append("final epsilon differs")
    # Bit for bit: two uninterrupted CPU runs with the same seeds are bit-identical, so the
    # resumed run must equal A exactly. Any difference between A and B is itself a failure
    # (a broken determinism rule), not a reason to compare more loosely.
    if not deterministic:
        problems.append(f"two uninterrupted runs differ (first: {ab['first_differences']}); "
                        "training must be bit-deterministic on CPU")  # fmt: skip
    for key in ("param_tensors_differing", "optimizer_leaves_differing", "metric_values_differing"):
        if res[key]:
            problems.append(f"resumed run: {key} = {res[key]} (first: {res['first_differences']})")
    if not any(k["from"] == "first checkpoint" and k["checkpoint_update_after"] for k in kills):
        problems.append("no kill landed after a checkpoint, so no run resumed from one")
    # A run that started over would reproduce A as well (training is deterministic): the last
    # run must say that it resumed, and from the checkpoint that the last kill left.
    if final_from is not None and f"at update {final_from} of {u}" not in final_log:
        problems.append(f"the last run did not resume from update {final_from} (log: {logfile})")
    killed_count = sum(k["killed"] for k in kills)
    return {
        "name": "train",
        "passed": not problems,
        "problems": problems,
        "updates": u,
        "reference_seconds": round(t_ref, 1),
        "uninterrupted_runs_bit_identical": deterministic,
        "kills": killed_count,
        "resumes_from_checkpoint": sum(k["resume"] for k in kills) + (1 if "--resume" in final_cmd else 0),
        "trials": kills,
        "resumed_vs_reference": res,
    }


# --- dataset dump --------------------------------------------------------------------------


def has_dump(binary: Path) -> bool:
    if not binary.is_file():
        return False
    out = subprocess.run([str(binary), "--help"], capture_output=True, text=True, check=False).stdout
    return any(line.split()[:1] == ["dump"] for line in out.splitlines())


def dump_command(binary: Path, out: Path) -> list[str]:
    return [str(binary), "dump", "--setup", "plain", "--scenes", "20", "--shard-size", "5", "--seed", "1",
            "--out", str(out)]  # fmt: skip


def check_dump_dir(d: Path) -> dict[str, Any]:
    manifest = json.loads((d / "manifest.json").read_text())
    for entry in manifest["shards"]:
        f = d / entry["file"]
        if not f.is_file():
            raise Failure(f"dump {d}: shard {entry['file']} is in the manifest but missing")
        if f.stat().st_size != entry["size_bytes"] or sha256(f) != entry["sha256"]:
            raise Failure(f"dump {d}: shard {entry['file']} does not match its manifest entry")
    leftovers = sorted(p.name for p in d.iterdir() if p.suffix in (".partial", ".tmp"))
    if leftovers:
        raise Failure(f"dump {d}: temporary files left behind: {leftovers}")
    listed = {e["file"] for e in manifest["shards"]}
    extra = sorted(p.name for p in d.glob("*.mcap") if p.name not in listed)
    if extra:
        raise Failure(f"dump {d}: shard files not in the manifest: {extra}")
    return manifest


def experiment_dump(args: argparse.Namespace, rng: random.Random, work: Path) -> dict[str, Any]:
    binary = Path(args.binary)
    if not has_dump(binary):
        raise Failure(f"{binary} has no `dump` subcommand (build it: cargo build --release --bin circumspect)")
    logfile = work / "dump.log"
    ref = work / "dump_ref"
    log("dump: reference dump ...")
    t_ref, _ = run_to_end(dump_command(binary, ref), logfile, args.timeout)
    ref_manifest = check_dump_dir(ref)
    n_shards = len(ref_manifest["shards"])
    log(f"dump: reference took {t_ref:.1f}s, {n_shards} shards")
    problems: list[str] = []
    rounds: list[dict[str, Any]] = []
    for r in range(args.dump_rounds):
        # Each round: a fresh directory, killed --kills times (each a random delay within one
        # uninterrupted dump's time, start-up included; a kill that comes after the dump has
        # ended is rerun with a shorter delay), then one last run that must complete it.
        out = work / f"dump_killed_{r}"
        trials: list[dict[str, Any]] = []
        for k in range(args.kills):

            def attempt(scale: float, out: Path = out) -> tuple[bool, int, float]:
                delay = rng.uniform(0.0, 1.0) * t_ref * scale
                killed, rc = run_and_kill(dump_command(binary, out), logfile, delay)
                return killed, rc, delay

            killed, rc, delay, attempts = kill_must_land(attempt, out, work / "snapshot", f"dump round {r} kill {k}",
                                                         logfile)  # fmt: skip
            mpath = out / "manifest.json"
            done = len(json.loads(mpath.read_text())["shards"]) if mpath.is_file() else 0
            partial = sorted(p.name for p in out.glob("*.partial")) if out.is_dir() else []
            trials.append({"delay_s": round(delay, 3), "attempts": attempts, "killed": killed, "rc": rc,
                           "shards_done": done, "partial_left": partial})  # fmt: skip
        run_to_end(dump_command(binary, out), logfile, args.timeout)
        manifest = check_dump_dir(out)
        if manifest != ref_manifest:
            diff = [k for k in ref_manifest if ref_manifest.get(k) != manifest.get(k)]
            problems.append(f"round {r}: manifest differs from the uninterrupted dump's in {diff}")
        # Idempotence: one more run over a complete dump must change nothing.
        before = {p.name: sha256(p) for p in out.iterdir()}
        run_to_end(dump_command(binary, out), logfile, args.timeout)
        if before != {p.name: sha256(p) for p in out.iterdir()}:
            problems.append(f"round {r}: re-running over a complete dump changed its files")
        kills = sum(t["killed"] for t in trials)
        rounds.append({"round": r, "kills": kills, "trials": trials})
        log(f"dump: round {r}: {kills} kills, shards done after each: {[t['shards_done'] for t in trials]}, "
            f"manifest equal: {manifest == ref_manifest}")  # fmt: skip
    return {
        "name": "dump",
        "passed": not problems,
        "problems": problems,
        "reference_seconds": round(t_ref, 2),
        "kills": sum(x["kills"] for x in rounds),
        "rounds": rounds,
        "shards": [(e["file"], e["sha256"][:16]) for e in ref_manifest["shards"]],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seed", type=int, default=8, help="seed of the kill points (default 8)")
    ap.add_argument("--kills", type=int, default=4, help="SIGKILLs per training run / per dump round (default 4)")
    ap.add_argument("--dump-rounds", type=int, default=4, help="fresh dump directories to kill into (default 4)")
    ap.add_argument("--updates", type=int, default=150, help="training updates of the tiny run (default 150)")
    ap.add_argument("--only", choices=["train", "dump"], help="run one experiment only")
    ap.add_argument("--binary", default=str(REPO / "target/release/circumspect"), help="circumspect CLI binary")
    ap.add_argument("--work", type=Path, help="work directory (default: a fresh temporary one, removed on success)")
    ap.add_argument("--timeout", type=float, default=900, help="seconds allowed to one uninterrupted run")
    ap.add_argument("--report", type=Path, help="write the results as JSON here")
    args = ap.parse_args()

    # Mesa's EGL probe wants a runtime dir (as the Makefile sets up).
    if not os.environ.get("XDG_RUNTIME_DIR"):
        xdg = Path(f"/tmp/xdg-runtime-{os.getuid()}")
        xdg.mkdir(mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = str(xdg)
    work = args.work or Path(tempfile.mkdtemp(prefix="kill_resume."))
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    log(f"seed {args.seed}, {args.kills} kills per experiment, work dir {work}")
    results: list[dict[str, Any]] = []
    ok = True
    for name, fn in (("train", experiment_train), ("dump", experiment_dump)):
        if args.only and args.only != name:
            continue
        try:
            res = fn(args, rng, work)
        except (Failure, subprocess.TimeoutExpired, OSError, KeyError, ValueError) as exc:
            res = {"name": name, "passed": False, "problems": [f"{type(exc).__name__}: {exc}"]}
        results.append(res)
        ok &= bool(res["passed"])
        status = "PASS" if res["passed"] else "FAIL"
        log(f"{name}: {status} {res.get('problems') or ''}")
    if args.report:
        args.report.write_text(json.dumps(results, indent=2, default=str))
    print(json.dumps(results, indent=2, default=str))
    if ok and not args.work:
        shutil.rmtree(work, ignore_errors=True)
    elif not ok:
        log(f"kept {work} for inspection")
    log("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
