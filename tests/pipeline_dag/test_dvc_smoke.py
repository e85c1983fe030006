"""A smoke `dvc repro` of the two episode stages on tiny params in a temporary copy of the repo, and the
check that a changed param marks exactly the stages downstream of it: a fresh test draw
(`episodes.test_seed`) rebuilds the test side only."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from pipeline import dvc_stages

REPO = Path(__file__).resolve().parents[2]
TINY = {
    "n_train": 4,
    "n_validation": 2,
    "n_in_distribution": 2,
    "n_novel_scenes": 2,
    "n_novel_tasks": 2,
    "max_predicates": 2,
}


def run(cmd, cwd, extra_env: dict | None = None):
    env_bin = str(Path(sys.executable).parent)
    proc = subprocess.run(
        cmd,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=900,
        env={"PATH": f"{env_bin}:/usr/bin:/bin", "HOME": str(cwd), "DO_NOT_TRACK": "1", **(extra_env or {})},
    )
    assert proc.returncode == 0, f"{cmd}: {proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return proc.stdout


def status(cwd) -> dict:
    return json.loads(run([str(Path(sys.executable).parent / "dvc"), "status", "--json"], cwd) or "{}")


TEST_SIDE = {"build_test_episodes", "synthesize_test", "evaluate_critics", "evaluate", "report"}


def downstream(stages: dict, start: str) -> set[str]:
    """Stages that read (transitively) an out of `start`, from dvc.yaml's deps and outs."""
    outs = {
        name: {o if isinstance(o, str) else next(iter(o)) for o in st.get("outs", [])} for name, st in stages.items()
    }
    found, todo = set(), [start]
    while todo:
        produced = outs[todo.pop()]
        for name, st in stages.items():
            deps = {d if isinstance(d, str) else next(iter(d)) for d in st["deps"]}
            if name not in found and any(d == o or d.startswith(o + "/") for d in deps for o in produced):
                found.add(name)
                todo.append(name)
    return found


def test_only_the_test_side_reads_the_test_episodes():
    stages = dvc_stages.load(REPO / "dvc.yaml")
    assert {"build_test_episodes"} | downstream(stages, "build_test_episodes") == TEST_SIDE
    tracking_episodes = {n for n, st in stages.items() for p in st.get("params", []) if str(p).startswith("episodes")}
    # only the test stage tracks the whole section (test_seed with it); build_episodes lists its keys
    assert [n for n, st in stages.items() if "episodes" in st.get("params", [])] == ["build_test_episodes"]
    assert "episodes.test_seed" not in stages["build_episodes"]["params"]
    assert tracking_episodes == {"build_episodes", "build_test_episodes"}


def test_dvc_repro_episode_stages_and_param_change(tmp_path):
    work = tmp_path / "repo"
    work.mkdir()
    for item in ["dvc.yaml", "stages", "pipeline", "metrics", ".dvc"]:
        src = REPO / item
        if src.is_dir():
            shutil.copytree(src, work / item, ignore=shutil.ignore_patterns("__pycache__", "tmp", "cache"))
        elif src.exists():
            shutil.copy(src, work / item)
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["episodes"].update(TINY)
    params["episodes"]["apartment_dir"] = str(REPO.parent / "shared" / "virtualhome" / "scenes")
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    run(["git", "init", "-q"], work)
    dvc = str(Path(sys.executable).parent / "dvc")
    run([dvc, "repro", "build_test_episodes"], work)
    assert (work / "data/episodes/train.parquet").exists()
    assert (work / "data/test_episodes/novel_scenes.parquet").exists()
    assert not (work / "data/episodes/novel_scenes.parquet").exists()
    metrics = json.loads((work / "reports/test_episodes_metrics.json").read_text())
    assert metrics["expert_success_rate"] == 1.0
    st = status(work)
    assert "build_episodes" not in st and "build_test_episodes" not in st

    # params of later stages leave both up to date
    params["planner"]["local"]["epochs"] = 1.5
    params["evaluation"]["candidate_budget"] = 3
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    st = status(work)
    assert "build_episodes" not in st and "build_test_episodes" not in st

    # a fresh test draw: the test episodes only
    train_before = (work / "data/episodes/train.parquet").read_bytes()
    test_before = (work / "data/test_episodes/in_distribution.parquet").read_bytes()
    params["episodes"]["test_seed"] += 1
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    st = status(work)
    assert "build_episodes" not in st
    assert st["build_test_episodes"] == [{"changed deps": {"params.yaml": {"episodes": "modified"}}}]
    run([dvc, "repro", "build_test_episodes"], work)
    assert (work / "data/episodes/train.parquet").read_bytes() == train_before
    assert (work / "data/test_episodes/in_distribution.parquet").read_bytes() != test_before

    # a generator param of train/validation makes both stale
    params["episodes"]["seed"] = 7
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    st = status(work)
    assert st["build_episodes"] == [{"changed deps": {"params.yaml": {"episodes.seed": "modified"}}}]
    assert "build_test_episodes" in st


def test_push_then_pull_into_a_fresh_clone_is_current(tmp_path):
    """A reviewer's path: results pushed to the remote, a fresh clone pulls them, nothing is stale."""
    work = tmp_path / "repo"
    work.mkdir()
    for item in ["dvc.yaml", "stages", "pipeline", "metrics", ".dvc", "scripts", ".gitignore", ".dvcignore"]:
        src = REPO / item
        if src.is_dir():
            shutil.copytree(src, work / item, ignore=shutil.ignore_patterns("__pycache__", "tmp", "cache"))
        elif src.exists():
            shutil.copy(src, work / item)
    (work / ".dvc" / "config.local").unlink(missing_ok=True)
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["episodes"].update(TINY)
    params["episodes"]["apartment_dir"] = str(REPO.parent / "shared" / "virtualhome" / "scenes")
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    dvc = str(Path(sys.executable).parent / "dvc")
    run(["git", "init", "-q"], work)
    run([dvc, "repro", "build_episodes"], work)
    remote = tmp_path / "remote"
    env_remote = {"DDCG_DVC_REMOTE": str(remote), "DVC": dvc}
    run(["bash", "scripts/share.sh", "push", "build_episodes"], work, env_remote)
    assert any(remote.rglob("*")), "nothing was pushed"
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    run([*git, "add", "-A"], work)
    run([*git, "commit", "-qm", "tiny run"], work)

    clone = tmp_path / "clone"
    run(["git", "clone", "-q", str(work), str(clone)], tmp_path)
    assert not (clone / "data/episodes").exists()
    run(["bash", "scripts/share.sh", "pull", "build_episodes"], clone, env_remote)
    assert (clone / "data/episodes/train.parquet").read_bytes() == (work / "data/episodes/train.parquet").read_bytes()
    assert "build_episodes" not in status(clone)
