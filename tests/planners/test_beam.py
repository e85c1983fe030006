"""The grammar's beam search returns what transformers' beam search with the grounding processor returns (same
candidates, same order, same scores) on 200+ prompts of generated episodes, with fewer model calls."""

import pytest

from pipeline.planners.base import PlannerContext
from pipeline.planners.local import LocalPlanner, PromptFormat, demonstrations, policy_prompt, train_local_planner
from pipeline.tasks.expert import expert_plan
from pipeline.tasks.generator import GoalPolicy, PlacementPolicy, episode_rng, generate_episode, load_apartment
from pipeline.tasks.replay import expert_steps
from tests.params_helpers import section
from tests.training_helpers import one_training_thread


@pytest.fixture(scope="module")
def planner_and_prompts(apartment1, tmp_path_factory):
    apt = load_apartment(apartment1)
    episodes = []
    for i in range(40):
        rng, ep = episode_rng(0, "train", i), None
        while ep is None:
            ep = generate_episode(apt, rng, GoalPolicy(max_predicates=3), PlacementPolicy(), 3, f"b_{i}", "train", 0)
        ep.expert_plan = expert_plan(ep)
        episodes.append(ep)
    params = section(
        "planner.local", n_layer=1, n_head=2, n_embd=32, epochs=4, batch_size=16, learning_rate=3e-3, max_length=512
    )
    out = tmp_path_factory.mktemp("beam_planner")
    with one_training_thread():
        demos = demonstrations(episodes[:20], PromptFormat.from_params(params))
        train_local_planner(demos, demos[:8], params, out)
    planner = LocalPlanner(out)
    prompts, finals = [], []
    for ep in episodes:
        steps = list(expert_steps(ep, include_final=True))  # each step keeps its own observation
        for j, step in enumerate(steps):
            ctx = PlannerContext(ep.goal, ep.goal_text, step.observation, step.history, [], ep.goal_classes())
            known = ctx.observation.known()
            prompt, real = policy_prompt(ctx, planner.prompt_format)
            (finals if j == len(steps) - 1 else prompts).append(
                (prompt, frozenset(n for n, i in real.items() if i in known))
            )
    planner.finals = finals  # where the goal holds: the expert's next word is the stop
    return planner, prompts


def test_same_beams_as_transformers_beam_search(planner_and_prompts):
    planner, prompts = planner_and_prompts
    assert len(prompts) >= 200
    for j, (prompt, visible) in enumerate(prompts):
        k = (8, 10, 4)[j % 3]  # DDCG's 8, with rejected actions 10, LID's 4
        new = planner._beam_search(prompt, k, visible)
        old = planner._beam_search(prompt, k, visible, reference=True)
        assert [t for t, _ in new] == [t for t, _ in old], prompt
        assert [s for _, s in new] == pytest.approx([s for _, s in old], abs=1e-5), prompt


def test_forced_tokens_cost_no_model_call(planner_and_prompts):
    planner, prompts = planner_and_prompts
    calls = []
    hook = planner.model.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[1]))
    try:
        for prompt, visible in prompts[:20]:
            calls.clear()
            beams = planner._beam_search(prompt, 8, visible)
            longest = max(len(planner.tokenizer(t)["input_ids"]) for t, _ in beams)
            # the prompt once, then one call per decoded token except the forced ones fed with their predecessor
            assert calls[0] > 1 and 2 in calls[1:]
            assert len(calls) - 1 < longest
    finally:
        hook.remove()


def test_no_beam_is_the_stop_where_it_is_not_offered(planner_and_prompts):
    """At the states where the policy learned to stop, its beams hold the stop; without `allow_stop` none does,
    the search is still transformers' (same beams and scores), and the best action keeps its score."""
    planner, _ = planner_and_prompts
    offered = [planner._beam_search(p, 8, v) for p, v in planner.finals]
    assert sum("done" in [t for t, _ in beams] for beams in offered) >= len(offered) // 2
    for (prompt, visible), with_stop in zip(planner.finals, offered):
        new = planner._beam_search(prompt, 8, visible, allow_stop=False)
        old = planner._beam_search(prompt, 8, visible, reference=True, allow_stop=False)
        assert "done" not in [t for t, _ in new] and len(new) == 8
        assert [t for t, _ in new] == [t for t, _ in old]
        assert [s for _, s in new] == pytest.approx([s for _, s in old], abs=1e-5)
        best_action = next((t, s) for t, s in with_stop if t != "done")
        assert new[0] == pytest.approx(best_action)  # masking the first token leaves the actions' scores as they are
