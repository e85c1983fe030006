"""The `local` planner trains on expert demonstrations and proposes parsed candidates with log-probabilities."""
import json

import pytest

from pipeline.config import LocalPlannerParams
from pipeline.planners.base import PlannerContext
from pipeline.planners.local import CheckpointError, LocalPlanner, build_tokenizer, demonstrations, detokenize, train_local_planner
from pipeline.text import RENDERING_VERSION, RenderingMismatch
from tests.fixtures import kitchen_episode


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    episodes = [kitchen_episode(1, "a"), kitchen_episode(2, "b"), kitchen_episode(1, "c", into="table")]
    examples = demonstrations(episodes)
    out = tmp_path_factory.mktemp("planner")
    params = LocalPlannerParams(n_layer=2, n_head=2, n_embd=64, epochs=60, batch_size=8, learning_rate=3e-3, max_length=256)
    meta = train_local_planner(examples, examples[:4], params, out)
    return out, meta, episodes


def test_demonstrations_cover_every_step_and_done():
    ep = kitchen_episode(1)
    ex = demonstrations([ep])
    assert len(ex) == len(ep.expert_plan) + 1
    assert ex[0].target == "walk microwave(297)" and ex[-1].target == "done"


def test_detokenize_joins_ids():
    assert detokenize(["putin", "plate", "(", "5001", ")", "sink", "(", "231", ")", "[EOS]"]) == "putin plate(5001) sink(231)"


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
    out, _, _ = trained
    with pytest.raises(CheckpointError, match="planner_meta.json"):
        LocalPlanner(tmp_path)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "planner_meta.json").write_text(json.dumps({"rendering": RENDERING_VERSION}))
    (broken / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="broken"):
        LocalPlanner(broken)
    other = tmp_path / "other"
    other.mkdir()
    (other / "planner_meta.json").write_text(json.dumps({"rendering": "some-other-v0"}))
    with pytest.raises(RenderingMismatch):
        LocalPlanner(other)
