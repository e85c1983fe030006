"""Episode generator: placements from the resources, patch semantics, determinism, bad input."""

import json

import pytest
from pydantic import ValidationError
from virtualhome_eval.simulation.evolving_graph.environment import Relation

from pipeline.config import EpisodesParams, ParamsError
from pipeline.env import resources
from pipeline.env.graph_io import GraphError
from pipeline.tasks.flow import build_episodes_flow
from pipeline.tasks.generator import (
    SPLITS,
    EpisodeGenerationError,
    GoalPolicy,
    PlacementPolicy,
    episode_rng,
    generate_episode,
    load_apartment,
)
from pipeline.tasks.splits import load_split
from tests.tasks.build_helpers import build_both
from tests.params_helpers import default_params, section


def tiny(scenes_dir, **kw) -> EpisodesParams:
    base = dict(
        apartment_dir=str(scenes_dir),
        n_train=8,
        n_validation=3,
        n_in_distribution=3,
        n_novel_scenes=4,
        n_novel_tasks=4,
        shortest_plan_episodes=1,
    )
    return section("episodes", **{**base, **kw})


@pytest.fixture(scope="module")
def episodes(apartment1):
    apt = load_apartment(apartment1)
    out = []
    for i in range(12):
        rng = episode_rng(0, "train", i)
        ep = None
        while ep is None:
            ep = generate_episode(apt, rng, GoalPolicy(max_predicates=4), PlacementPolicy(), 3, f"t_{i}", "train", 0)
        out.append(ep)
    return apt, out


def test_placements_are_allowed_by_the_resources(apartment1):
    apt = load_apartment(apartment1)
    placing = resources.object_placing()
    for obj, pls in apt.placements.items():
        allowed = {("INSIDE" if d["relation"] == "IN" else "ON", d["destination"]) for d in placing[obj]}
        for pl in pls:
            assert (pl.relation, pl.dest_class) in allowed
            assert apt.nodes[pl.dest_id]["class_name"] == pl.dest_class
            assert pl.room_id in apt.rooms


def test_patch_adds_fresh_objects_in_rooms_at_allowed_destinations(episodes):
    apt, eps = episodes
    props = resources.properties_data()
    for ep in eps:
        new = {n["id"]: n for n in ep.patch.add_nodes}
        assert new and min(new) > apt.max_id
        for i, n in new.items():
            assert sorted(props[n["class_name"]]) == n["properties"]
            edges = [e for e in ep.patch.add_edges if e["from_id"] == i]
            rooms = [e["to_id"] for e in edges if e["relation_type"] == "INSIDE" and e["to_id"] in apt.rooms]
            dests = [e for e in edges if e["to_id"] not in apt.rooms]
            assert len(rooms) == 1 and len(dests) == 1
            assert rooms[0] == apt.room_of[dests[0]["to_id"]]
        # the character: in exactly one room, close to nothing
        env, obs = ep.make_env()
        assert obs.close == frozenset()
        assert len([r for r in env.state.get_node_ids_from(apt.char_id, Relation.INSIDE) if r in apt.rooms]) == 1


def test_goal_semantics_at_the_start(episodes):
    _, eps = episodes
    seen_kinds = set()
    for ep in eps:
        env, _ = ep.make_env()
        assert 1 <= len(ep.goal.predicates) <= 4
        assert not any(ep.goal.satisfied(env.state)), ep.goal.keys()
        for p in ep.goal.predicates:
            seen_kinds.add(p.kind)
            states = {s.name for s in env.node(p.target_id).states}
            if p.kind == "CLOSED":
                assert "OPEN" in states
            if p.kind == "SWITCHED_ON":
                assert "OFF" in states and "PLUGGED_OUT" not in states
            # the target can be seen from its room: no closed thing holds it (counters hold sinks)
            holders = env.state.get_node_ids_from(p.target_id, Relation.INSIDE)
            assert not any(
                env.node(c).category != "Rooms" and "CLOSED" in {s.name for s in env.node(c).states} for c in holders
            ), p.key()
            if p.obj is not None:  # enough objects of the class exist in the episode
                assert sum(1 for n in ep.patch.add_nodes if n["class_name"] == p.obj) >= p.count
        # a running appliance is never open
        for i, states in ep.patch.set_states.items():
            assert not ({"ON", "OPEN"} <= set(states))
    assert {"INSIDE", "ON"} <= seen_kinds


def test_same_params_give_byte_identical_files(tmp_path, scenes_dir, prefect):
    params = tiny(scenes_dir, shortest_plan_episodes=0)
    for run in ("a", "b"):
        build_both(params, tmp_path / run, tmp_path / run / "m.json")
    for s in SPLITS:
        d = "episodes" if s in ("train", "validation") else "test_episodes"
        assert (tmp_path / "a" / d / f"{s}.parquet").read_bytes() == (tmp_path / "b" / d / f"{s}.parquet").read_bytes()
    assert json.loads((tmp_path / "a" / "m.json").read_text()) == json.loads((tmp_path / "b" / "m.json").read_text())
    other = tiny(scenes_dir, shortest_plan_episodes=0, seed=1)
    build_episodes_flow(other, tmp_path / "c" / "episodes", tmp_path / "c" / "m.json")
    a = [e.goal_text for e in load_split(tmp_path / "a" / "episodes" / "train.parquet")]
    c = [e.goal_text for e in load_split(tmp_path / "c" / "episodes" / "train.parquet")]
    assert a != c


def test_missing_and_malformed_apartment_files_name_the_file(tmp_path):
    with pytest.raises(GraphError, match="nope.json"):
        load_apartment(tmp_path / "nope.json")
    bad = tmp_path / "bad_graph.json"
    bad.write_text("{not json")
    with pytest.raises(GraphError, match="bad_graph.json"):
        load_apartment(bad)
    bad.write_text(json.dumps({"nodes": []}))
    with pytest.raises(GraphError, match="bad_graph.json"):
        load_apartment(bad)


def test_bad_apartment_in_the_directory_stops_the_build_and_writes_nothing(tmp_path, apartment1, prefect):
    d = tmp_path / "apartments"
    d.mkdir()
    (d / "A_graph.json").write_text(apartment1.read_text())
    (d / "B_graph.json").write_text("[1, 2")
    params = section(
        "episodes",
        apartment_dir=str(d),
        held_out_apartments=["A"],
        n_train=2,
        n_validation=1,
        n_in_distribution=1,
        n_novel_scenes=1,
        n_novel_tasks=1,
    )
    with pytest.raises(GraphError, match="B_graph.json"):
        build_episodes_flow(params, tmp_path / "data" / "episodes", tmp_path / "m.json")
    assert not (tmp_path / "data" / "episodes").exists() and not (tmp_path / "m.json").exists()


def test_apartment_without_goal_targets_is_a_clear_error(tmp_path):
    graph = {
        "nodes": [
            {"id": 1, "class_name": "bedroom", "category": "Rooms", "properties": [], "states": []},
            {"id": 2, "class_name": "character", "category": "Characters", "properties": [], "states": []},
            {"id": 3, "class_name": "desk", "category": "Furniture", "properties": ["SURFACES"], "states": []},
        ],
        "edges": [
            {"from_id": 2, "relation_type": "INSIDE", "to_id": 1},
            {"from_id": 3, "relation_type": "INSIDE", "to_id": 1},
        ],
    }
    f = tmp_path / "Empty_graph.json"
    f.write_text(json.dumps(graph))
    with pytest.raises(EpisodeGenerationError, match=r"Empty_graph.json.*none of the goal targets"):
        load_apartment(f)


def test_params_out_of_range_and_unknown_keys(scenes_dir, prefect):
    with pytest.raises(ValidationError):
        section("episodes", n_train=0)
    with pytest.raises(ValidationError):
        section("episodes", held_out_pair_fraction=1.5)
    with pytest.raises(ValidationError):
        section("episodes", min_predicates=3, max_predicates=2)
    with pytest.raises(ParamsError, match="episodes.bogus: unknown key"):
        default_params(episodes={"bogus": 1})
    with pytest.raises(ParamsError, match="episodes.n_train"):
        default_params(episodes={"n_train": "many"})
    with pytest.raises(EpisodeGenerationError, match="episodes.held_out_apartments"):
        build_episodes_flow(
            tiny(scenes_dir, held_out_apartments=["NoSuchScene"]), "/nonexistent/never", "/nonexistent/m.json"
        )
    with pytest.raises(EpisodeGenerationError, match="episodes.apartment_dir"):
        build_episodes_flow(tiny("/nonexistent/apartments"), "/nonexistent/never", "/nonexistent/m.json")
