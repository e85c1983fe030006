"""The `local` planner trains on expert demonstrations and proposes parsed candidates with log-probabilities."""

import json
import re

import pytest

from pipeline.planners.base import PlannerContext
from pipeline.planners.local import (
    CheckpointError,
    LocalPlanner,
    PromptFormat,
    anonymize_ids,
    build_tokenizer,
    demonstrations,
    detokenize,
    restore_ids,
    train_local_planner,
)
from pipeline.text import RENDERING_VERSION, RenderingMismatch
from tests.fixtures import kitchen_episode
from tests.params_helpers import section
from tests.training_helpers import one_training_thread


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    episodes = [kitchen_episode(1, "a"), kitchen_episode(2, "b"), kitchen_episode(1, "c", into="table")]
    out = tmp_path_factory.mktemp("planner")
    params = section(
        "planner.local", n_layer=2, n_head=2, n_embd=64, epochs=60, batch_size=8, learning_rate=3e-3, max_length=256
    )
    examples = demonstrations(episodes, PromptFormat.from_params(params))
    with one_training_thread():
        meta = train_local_planner(examples, examples[:4], params, out)
    return out, meta, episodes


def test_demonstrations_cover_every_step_and_done():
    ep = kitchen_episode(1)
    ex = demonstrations([ep], PromptFormat())
    assert len(ex) == len(ep.expert_plan) + 1
    assert ex[-1].target == "done" and ex[0].target.startswith("walk dining_room(")
    # ids are renumbered by first mention, jointly over the prompt and the target
    number = {int(m) for m in re.findall(r"\((\d+)\)", ex[0].prompt + ex[0].target)}
    assert number == set(range(len(number)))
    assert f"dining_room({ex[0].target.split('(')[1]}" in ex[0].prompt


def test_anonymized_ids_are_pointers_within_the_text():
    text = (
        "goal: put 1 plate inside the microwave(297) | room: kitchen(201)"
        " | see: plate(901)[on counter(230)] microwave(297)"
    )
    anon, real = anonymize_ids(text)
    assert (
        anon
        == "goal: put 1 plate inside the microwave(0) | room: kitchen(1) | see: plate(2)[on counter(3)] microwave(0)"
    )
    assert restore_ids("putin plate(2) microwave(0)", real) == "putin plate(901) microwave(297)"
    shifted = re.sub(r"\((\d+)\)", lambda m: f"({int(m.group(1)) + 77})", text)
    assert anonymize_ids(shifted)[0] == anon  # the same scene under other ids reads the same


def test_detokenize_joins_ids():
    assert (
        detokenize(["putin", "plate", "(", "5001", ")", "sink", "(", "231", ")", "[EOS]"])
        == "putin plate(5001) sink(231)"
    )


def test_every_id_is_one_token():
    tok = build_tokenizer(["walk plate(12)"])
    ids = tok("grab plate(999)", add_special_tokens=False)["input_ids"]
    assert tok.convert_ids_to_tokens(ids) == ["[UNK]", "plate", "(", "999", ")"]


def test_trained_policy_imitates_and_returns_ranked_candidates(trained):
    out, meta, episodes = trained
    planner = LocalPlanner(out, num_beams=4)
    ep = episodes[0]
    env, obs = ep.make_env()
    ctx = PlannerContext(ep.goal, ep.goal_text, obs, [], [], ep.goal_classes())
    cands = planner.propose(ctx, n=3)
    assert 1 <= len(cands) <= 3
    assert cands[0].action is not None and cands[0].action.script() == ep.expert_plan[0]
    assert [c.logprob for c in cands] == sorted((c.logprob for c in cands), reverse=True)
    # deterministic
    assert [c.text for c in LocalPlanner(out).propose(ctx, 3)] == [c.text for c in cands]
    # feedback naming the top action removes it from this step's candidates
    ctx.feedback = [f"infeasible: {cands[0].text}"]
    assert cands[0].text not in [c.text for c in planner.propose(ctx, 3)]


def test_proposals_do_not_depend_on_the_scene_s_id_numbers(trained):
    """The held-out apartments number their objects differently: a scene whose every id is shifted gets
    the same proposals, shifted."""
    from dataclasses import replace

    out, _, episodes = trained
    planner = LocalPlanner(out, num_beams=4)
    ep = episodes[1]
    _, obs = ep.make_env()
    s = lambda i: i + 40  # noqa: E731
    moved = replace(
        obs,
        room=(obs.room[0], s(obs.room[1])),
        rooms=tuple((n, s(i)) for n, i in obs.rooms),
        holding=tuple((n, s(i)) for n, i in obs.holding),
        close=frozenset(s(i) for i in obs.close),
        within_reach=frozenset(s(i) for i in obs.reach),
        objects=tuple(
            replace(o, id=s(o.id), inside=tuple(map(s, o.inside)), on=tuple(map(s, o.on))) for o in obs.objects
        ),
    )
    shift = lambda text: re.sub(r"\((\d+)\)", lambda m: f"({s(int(m.group(1)))})", text)  # noqa: E731
    here = planner.propose(PlannerContext(ep.goal, ep.goal_text, obs, [], [], ep.goal_classes()), 3)
    there = planner.propose(PlannerContext(ep.goal, shift(ep.goal_text), moved, [], [], ep.goal_classes()), 3)
    assert len(here) == 3 and [c.logprob for c in there] == pytest.approx([c.logprob for c in here])
    assert [c.text for c in there] == [shift(c.text) for c in here]
    assert any(c.action is not None for c in there)  # grounded back to the shifted scene's objects


def test_policy_solves_a_training_episode_closed_loop(trained):
    out, _, episodes = trained
    planner = LocalPlanner(out)
    ep = episodes[0]
    env, obs = ep.make_env()
    history = []
    for _ in range(10):
        c = planner.propose(PlannerContext(ep.goal, ep.goal_text, obs, history, [], ep.goal_classes()), 1)[0]
        if c.action is None:
            break
        env.step(c.action)
        history.append(c.text)
        obs = env.observe()
    assert ep.goal.holds(env.state)


def test_checkpoint_errors(trained, tmp_path):
    out, meta, _ = trained
    with pytest.raises(CheckpointError, match="planner_meta.json"):
        LocalPlanner(tmp_path)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "planner_meta.json").write_text(json.dumps({"rendering": RENDERING_VERSION, "ids": meta["ids"]}))
    (broken / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="broken"):
        LocalPlanner(broken)
    real_ids = tmp_path / "real_ids"  # a policy from before ids were renumbered
    real_ids.mkdir()
    (real_ids / "planner_meta.json").write_text(json.dumps({"rendering": RENDERING_VERSION}))
    with pytest.raises(CheckpointError, match="node ids"):
        LocalPlanner(real_ids)
    other = tmp_path / "other"
    other.mkdir()
    (other / "planner_meta.json").write_text(json.dumps({"rendering": "some-other-v0"}))
    with pytest.raises(RenderingMismatch):
        LocalPlanner(other)


def test_grounded_decoding_copies_objects_from_the_prompt():
    from pipeline.planners.local import GroundedActionLogitsProcessor

    tok = build_tokenizer(
        ["grab fork(431) putback fork(431) table(12) walk kitchen(5) done see: fork(433)[on table(12)]"]
    )
    t = lambda s: tok(s, add_special_tokens=False)["input_ids"]  # noqa: E731
    prompt = t(
        "room: kitchen(5) | see: fork(431) table(12) fork(433)[on table(12)] | history: none =>"
    )  # `)[` closes too
    proc = GroundedActionLogitsProcessor(tok, [prompt], len(prompt))
    objects = proc.objects[0]
    name = lambda w: tok.convert_tokens_to_ids(w)  # noqa: E731
    assert set(proc.allowed([], objects)) == set(t("grab putback walk done"))  # a verb or done first
    assert proc.allowed(t("done"), objects) == [tok.eos_token_id]
    assert set(proc.allowed(t("grab"), objects)) == {name("kitchen"), name("fork"), name("table")}
    assert proc.allowed(t("grab fork"), objects) == t("(")
    assert proc.allowed(t("grab fork ("), objects) == sorted(t("431 433"))  # only ids the prompt gives a fork
    assert proc.allowed(t("grab fork ( 433"), objects) == t(")")
    assert proc.allowed(t("grab fork ( 433 )"), objects) == [tok.eos_token_id]  # grab has its one argument
    assert name("table") in proc.allowed(t("putback fork ( 431 )"), objects)  # putback needs a second
    # with the ids the agent can see given, other ids the prompt names (a goal target elsewhere) are not offered
    seen = GroundedActionLogitsProcessor(tok, [prompt], len(prompt), [{5, 431, 12}])
    assert seen.allowed(t("grab fork ("), seen.objects[0]) == t("431")
    # the mask keeps only those tokens
    import torch

    scores = torch.zeros((2, len(tok)))
    ids = torch.tensor([prompt + t("grab fork ("), prompt + t("grab fork (")])
    out = proc(ids, scores)
    assert torch.isfinite(out[0]).nonzero().flatten().tolist() == sorted(t("431 433"))


def test_bench_next_action_accuracy_counts_top1_and_top4_per_verb(trained, tmp_path):
    """scripts/bench_planner.py's accuracy figures (they back the notes on the planner's ceiling): on the
    training episodes themselves the tiny policy is right at most steps, and the per-verb rates are shares."""
    import importlib.util
    import sys
    from pathlib import Path

    import pandas as pd

    out, _, episodes = trained
    path = tmp_path / "eps.parquet"
    pd.DataFrame([e.to_row() for e in episodes]).to_parquet(path)
    spec = importlib.util.spec_from_file_location(
        "bench_planner", Path(__file__).parents[2] / "scripts" / "bench_planner.py"
    )
    bench = importlib.util.module_from_spec(spec)
    sys.modules["bench_planner"] = bench
    spec.loader.exec_module(bench)
    res = bench.next_action_accuracy(LocalPlanner(out, num_beams=4), path, len(episodes))
    assert res["steps"] == sum(len(e.expert_plan) + 1 for e in episodes)  # every step and the final done
    assert res["top1"] > 0.5 and res["in_top4"] > 0.5
    assert set(res["in_top4_by_verb"]) == set(res["top1_by_verb"]) and "done" in res["in_top4_by_verb"]
    for rate in res["in_top4_by_verb"].values():
        assert 0.0 <= rate <= 1.0


def test_length_bucket_batches_cover_every_example_once_with_little_padding():
    import random

    from pipeline.planners.local import LengthBucketSampler, length_bucket_batches

    rng = random.Random(1)
    lengths = [rng.randint(50, 500) for _ in range(203)]
    batches = length_bucket_batches(lengths, 16, seed=0)
    flat = [i for b in batches for i in b]
    assert sorted(flat) == list(range(203))
    assert all(len(b) == 16 for b in batches[:-1]) and len(batches[-1]) == 203 % 16

    def padding(bs):
        return sum(len(b) * max(lengths[i] for i in b) - sum(lengths[i] for i in b) for b in bs)

    order = random.Random(0).sample(range(203), 203)
    shuffled = [order[k : k + 16] for k in range(0, 203, 16)]
    assert padding(batches) < padding(shuffled) / 3
    # the batches come in random order, not longest first, and each epoch draws anew
    first = [max(lengths[i] for i in b) for b in batches[:-1]]
    assert first[:8] != sorted(first[:8]) and first[:8] != sorted(first[:8], reverse=True)  # a pool's batches
    sampler = LengthBucketSampler(lengths, 16, seed=0)
    assert list(sampler) == flat and list(sampler) != flat
