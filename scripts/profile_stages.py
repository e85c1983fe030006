"""Profile every DVC stage with cProfile on a tiny config in a fresh copy of the repository -> reports/profile.md.

Usage: python scripts/profile_stages.py [--stages build_episodes,train_planner] [--top 15] [--out reports/profile.md]
                                        [--keep DIR] [--worktree] [--timeout 1800]
A subset still runs the stages it reads from first (unprofiled), so each profiled stage has its inputs."""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.profiling import (  # noqa: E402
    TINY_PARAMS,
    StageResult,
    flatten,
    last_line,
    load_stages,
    lookup,
    merge,
    profiled_command,
    render,
    summarise,
    upstream,
)

COPIED = ["dvc.yaml", "params.yaml", "stages", "pipeline", "metrics"]  # what the stages read besides their outputs
SCENES = REPO.parent / "shared" / "virtualhome" / "scenes"


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()


def make_workspace(work: Path, worktree: bool, commit: str) -> dict:
    """The copy (of `commit`, or of the working tree), with the tiny params written over its params.yaml;
    returns its own params.yaml."""
    work.mkdir(parents=True, exist_ok=True)
    if worktree:
        for item in COPIED:
            src = REPO / item
            if src.is_dir():
                shutil.copytree(src, work / item, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy(src, work / item)
    else:  # the committed files only: the profile is the named commit's
        archive = subprocess.run(["git", "archive", commit, *COPIED], cwd=REPO, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(work)], input=archive.stdout, check=True)
    raw = yaml.safe_load((work / "params.yaml").read_text())
    tiny = merge(raw, TINY_PARAMS)
    tiny["episodes"]["apartment_dir"] = str(SCENES)  # the copy is not beside ../shared
    (work / "params.yaml").write_text(yaml.safe_dump(tiny, sort_keys=False))
    return raw


def run(argv: list[str], work: Path, log: Path, timeout: float) -> tuple[int, float, bool]:
    env = {**os.environ, "PYTHONPATH": str(work), "PREFECT_HOME": str(work / ".prefect")}
    env.pop("PREFECT_API_URL", None)  # each stage starts its own ephemeral server, as under dvc repro
    start = time.perf_counter()
    with log.open("w") as out:
        proc = subprocess.Popen(argv, cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            rc, timed_out = proc.wait(timeout=timeout), False
        except subprocess.TimeoutExpired:
            # SIGINT first: cProfile writes its file on the way out, so a cut-off stage still has a profile
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            rc, timed_out = proc.returncode, True
    return rc, time.perf_counter() - start, timed_out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", help="comma-separated stage names (default: all)")
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--out", type=Path, default=REPO / "reports" / "profile.md")
    ap.add_argument("--keep", type=Path, help="make the workspace here and keep it (.prof files, logs, outputs)")
    ap.add_argument("--worktree", action="store_true", help="copy the working tree, not the committed files")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per stage")
    args = ap.parse_args()

    if args.keep and args.keep.exists() and any(args.keep.iterdir()):
        sys.exit(f"--keep {args.keep}: not empty")
    # read once, before the copy: a commit made while the stages run must not relabel the profile
    commit = git("rev-parse", "--short", "HEAD")
    dirty = args.worktree and bool(git("status", "--porcelain", "--", *COPIED))
    work = args.keep.resolve() if args.keep else Path(tempfile.mkdtemp(prefix="ddcg-profile-"))
    raw = make_workspace(work, args.worktree, commit)
    stages = load_stages(work / "dvc.yaml")
    names = {s.name for s in stages}
    chosen = set(args.stages.split(",")) if args.stages else names
    if chosen - names:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        sys.exit(f"unknown stage(s): {', '.join(sorted(chosen - names))}; dvc.yaml has {', '.join(sorted(names))}")
    needed = upstream(stages, chosen)
    (work / "profiles").mkdir()
    print(f"workspace {work}", flush=True)

    results, failed = [], set()
    started = time.perf_counter()
    try:
        for stage in (s for s in stages if s.name in needed):
            blocked = [p for p in failed if p in upstream(stages, {stage.name}) - {stage.name}]
            res = StageResult(stage)
            if blocked:
                res.error = f"not run: upstream {', '.join(sorted(blocked))} failed"
            else:
                prof = work / "profiles" / f"{stage.name}.prof"
                profiled = stage.name in chosen
                argv = profiled_command(stage.cmd, prof) if profiled else [sys.executable, *shlex.split(stage.cmd)[1:]]
                print(
                    f"[{stage.name}] {'profiling' if profiled else 'running (input of a profiled stage)'}", flush=True
                )
                log = work / "profiles" / f"{stage.name}.log"
                rc, res.wall_s, timed_out = run(argv, work, log, args.timeout)
                missing = [o for o in stage.outs if not (work / o).exists()]
                if timed_out:
                    res.error = f"timed out after {args.timeout:.0f} s (profile up to then)"
                elif rc != 0 or missing:
                    # cProfile swallows SystemExit (rc 0), so a missing output counts as a failure too
                    res.error = last_line(log.read_text(errors="replace"))
                    if rc == 0:
                        res.error = f"wrote no {missing[0]}: {res.error}"
                if profiled and prof.exists():
                    res.summary = summarise(prof, args.top, roots=(str(work),))
                print(f"[{stage.name}] {res.wall_s:.1f}s {'ok' if res.error is None else res.error}", flush=True)
            if res.error is not None:
                failed.add(stage.name)
            if stage.name in chosen:
                results.append(res)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    total = time.perf_counter() - started

    config = [(k, lookup(raw, k), v) for k, v in flatten(TINY_PARAMS).items()]
    config.append(("episodes.apartment_dir", raw["episodes"]["apartment_dir"], str(SCENES)))
    notes = [
        f"The {len(needed)} stages took {total / 60:.1f} min in all, from a fresh copy to the last stage.",
        "`planner.local.epochs` is raised, not cut: on its 200 examples one epoch is 13 steps, and 30 give the"
        " tiny planner about 400, so the evaluation stages profile a planner that has learned something.",
    ]
    if dirty:
        commit += " with uncommitted changes (--worktree)"
    unprofiled = sorted(needed - chosen)
    if unprofiled:
        notes.append(f"Run first without the profiler, for their outputs: {', '.join(unprofiled)}.")
    command = "python scripts/profile_stages.py" + (f" --stages {args.stages}" if args.stages else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(results, commit, config, args.top, command, notes))
    print(f"wrote {args.out} ({total / 60:.1f} min)")


if __name__ == "__main__":
    main()
