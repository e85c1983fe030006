"""Split properties proved on built files: disjointness, novel tasks, novel scenes (held-out
apartments and destinations), in-distribution; a tampered build is caught; atomic outputs."""

import json
import shutil

import pandas as pd
import pytest

from pipeline.config import EpisodesParams
from pipeline.tasks import splits as splits_module
from pipeline.tasks.expert import ExpertError
from pipeline.tasks.flow import build_test_episodes_flow
from tests.tasks.build_helpers import build_both, dirs
from pipeline.tasks.generator import SPLITS, load_apartment, placements_of
from tests.params_helpers import section
from pipeline.tasks.splits import SplitPropertyError, check_splits, config_key, load_split, load_splits


def small_params(scenes_dir=None, **kw) -> EpisodesParams:
    base = dict(
        apartment_dir=str(scenes_dir) if scenes_dir else None,
        seed=7,
        n_train=10,
        n_validation=3,
        n_in_distribution=4,
        n_novel_scenes=6,
        n_novel_tasks=4,
        shortest_plan_episodes=0,
    )
    return section("episodes", **{**base, **kw})


@pytest.fixture(scope="module")
def multi(tmp_path_factory, scenes_dir, prefect):
    out = tmp_path_factory.mktemp("multi")
    params = small_params(scenes_dir)
    (out / "reports").mkdir()
    metrics = build_both(params, out, out / "reports" / "episodes_metrics.json")
    return params, out, metrics


@pytest.fixture(scope="module")
def single(tmp_path_factory, prefect):
    out = tmp_path_factory.mktemp("single")
    params = small_params(None, n_train=6, n_validation=2, n_in_distribution=3, n_novel_scenes=3, n_novel_tasks=3)
    build_both(params, out, out / "m.json")
    return params, out


def test_built_splits_pass_the_property_check(multi):
    params, out, _ = multi
    summary = check_splits(dirs(out), params, replay=True)
    assert summary["episodes"] == {
        "train": 10,
        "validation": 3,
        "in_distribution": 4,
        "novel_scenes": 6,
        "novel_tasks": 4,
    }
    assert summary["expert_plans_replayed"] == 27


def test_splits_are_disjoint_on_the_files(multi):
    data = load_splits(*dirs(multi[1]))
    ids = [e.episode_id for eps in data.values() for e in eps]
    keys = [config_key(e) for eps in data.values() for e in eps]
    assert len(ids) == len(set(ids)) and len(keys) == len(set(keys))


def test_novel_tasks_and_scenes_and_in_distribution_on_the_files(multi):
    params, out, _ = multi
    data = load_splits(*dirs(out))
    train_sigs = {e.goal.signature() for e in data["train"]}
    assert all(e.goal.signature() not in train_sigs for e in data["novel_tasks"])
    assert all(e.goal.signature() in train_sigs for e in data["in_distribution"])
    held = set(params.held_out_apartments)  # TrimmedTestScene3 and 6 by default
    for s in ("train", "validation", "in_distribution", "novel_tasks"):
        assert not {e.apartment for e in data[s]} & held
    assert {e.apartment for e in data["novel_scenes"]} & held
    familiar = set().union(
        *(
            placements_of(e, load_apartment(e.apartment_path))
            for s in ("train", "validation", "in_distribution")
            for e in data[s]
        )
    )
    for e in data["novel_scenes"]:
        assert e.apartment in held or placements_of(e, load_apartment(e.apartment_path)) - familiar


def test_single_apartment_uses_held_out_destinations_only(single):
    params, out = single
    check_splits(dirs(out), params, replay=False)
    data = load_splits(*dirs(out))
    assert {e.apartment for eps in data.values() for e in eps} == {"TrimmedTestScene1"}
    familiar = set().union(*(placements_of(e) for s in ("train", "validation", "in_distribution") for e in data[s]))
    assert all(placements_of(e) - familiar for e in data["novel_scenes"])


def test_the_check_catches_a_leak(multi, tmp_path):
    params, out, _ = multi
    bad = tmp_path / "episodes"
    shutil.copytree(out / "episodes", bad)
    shutil.copytree(out / "test_episodes", bad, dirs_exist_ok=True)
    train = pd.read_parquet(bad / "train.parquet")
    nt = pd.read_parquet(bad / "novel_tasks.parquet")
    leak = train.iloc[[0]].assign(episode_id="novel_tasks_9999", split="novel_tasks")
    pd.concat([nt, leak], ignore_index=True).to_parquet(bad / "novel_tasks.parquet", index=False)
    with pytest.raises(SplitPropertyError) as err:
        check_splits(bad, params, replay=False)
    text = str(err.value)
    assert (
        "novel_tasks_9999" in text
        and "also in train" in text
        and "same apartment, initial configuration and goal" in text
    )
    assert "novel_tasks: 5 episodes, params ask for 4" in text


def test_load_split_gives_episode_records(multi):
    eps = load_split(multi[1] / "episodes" / "validation.parquet")
    assert len(eps) == 3 and all(e.split == "validation" and e.expert_plan for e in eps)
    row = pd.read_parquet(multi[1] / "episodes" / "validation.parquet").iloc[0].to_dict()
    assert eps[0].to_row() == row


def test_metrics_file(multi):
    metrics = json.loads((multi[1] / "reports" / "episodes_metrics.json").read_text())
    assert metrics["episodes_per_split"] == {"train": 10, "validation": 3}
    test = json.loads((multi[1] / "reports" / "test_metrics.json").read_text())
    assert test["episodes_per_split"] == {s: n for s, n in zip(SPLITS[2:], (4, 6, 4))}
    assert test["expert_success_rate"] == 1.0 and test["test_seed"] == multi[0].test_seed
    assert sum(test["episodes_per_apartment"]["novel_scenes"].values()) == 6
    assert metrics["expert_success_rate"] == 1.0
    assert {"mean", "min", "max", "p50", "p90"} <= set(metrics["plan_length"]["all"])


def test_a_failing_build_leaves_the_previous_outputs_untouched(multi, tmp_path, monkeypatch, prefect):
    params, out, _ = multi
    target = tmp_path / "test_episodes"
    shutil.copytree(out / "test_episodes", target)
    before = {p.name: p.read_bytes() for p in target.iterdir()}
    real = splits_module.expert_plan

    def failing(ep, env=None):
        if ep.split == "novel_tasks":
            raise ExpertError(f"episode {ep.episode_id}: injected failure")
        return real(ep, env)

    monkeypatch.setattr(splits_module, "expert_plan", failing)
    with pytest.raises(ExpertError, match="novel_tasks_0000"):
        build_test_episodes_flow(
            params.model_copy(update={"test_seed": 8}), out / "episodes", target, tmp_path / "m.json"
        )
    assert {p.name: p.read_bytes() for p in target.iterdir()} == before
    assert not (tmp_path / "m.json").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary leftovers


def test_a_fresh_test_draw_keeps_train_and_stays_disjoint(multi, tmp_path, prefect):
    params, out, _ = multi
    fresh = params.model_copy(update={"test_seed": params.test_seed + 1})
    build_test_episodes_flow(fresh, out / "episodes", tmp_path / "test_episodes", tmp_path / "m.json")
    check_splits((out / "episodes", tmp_path / "test_episodes"), fresh, replay=False)  # disjoint, novel, ...
    old = load_splits(out / "test_episodes")
    new = load_splits(tmp_path / "test_episodes")
    for s in ("in_distribution", "novel_scenes", "novel_tasks"):
        assert {config_key(e) for e in new[s]} != {config_key(e) for e in old[s]}
        assert all(e.seed == fresh.test_seed for e in new[s])
