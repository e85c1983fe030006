"""Every synthesized label is checked in the simulator."""

import pytest

from pipeline.critics.synthesis import SentenceSimilarity, hard_negatives, natural, perturbations, synthesize
from pipeline.env.actions import Action
from pipeline.env.parser import parse_action
from pipeline.tasks.replay import expert_steps
from pipeline.text import render_critic_input, short_action
from tests.fixtures import kitchen_episode


def synthesize_train(episodes, planner, similarity, *, negatives: int, suboptimal: int, beam: int):
    """`synthesize` of a train split, every state, with the part sizes a test names."""
    return synthesize(
        episodes,
        "train",
        planner,
        seed=0,
        max_states=None,
        negatives_per_state=negatives,
        suboptimal_per_state=suboptimal,
        beam_candidates=beam,
        similarity=similarity,
        progress=False,
    )


@pytest.fixture(scope="module")
def similarity():
    return SentenceSimilarity()


@pytest.fixture(scope="module")
def data(similarity):
    eps = [kitchen_episode(2, "k2"), kitchen_episode(1, "t1", into="table")]
    return eps, synthesize_train(eps, None, similarity, negatives=6, suboptimal=3, beam=0)


def test_parts_and_ranges(data):
    _, (df, stats) = data
    assert set(df.kind) == {"expert", "hard_negative", "suboptimal"}
    assert (df[df.kind == "expert"].score == 10).all()
    assert (df[df.kind == "hard_negative"].score < 3).all() and (df[df.kind == "hard_negative"].feasible == 0).all()
    sub = df[df.kind == "suboptimal"]
    assert ((sub.score >= 3) & (sub.score <= 9)).all() and (sub.feasible == 1).all()
    # every (state, expert action): walk to the kitchen, open, 4 per plate; no row at the goal (the episode ends)
    assert stats.rows_by_kind["expert"] == (1 + 2 + 2 * 4) + (1 + 4) == stats.states
    assert not (df.action == "done").any() and not df.text.str.endswith("|| action: done").any()


class _RecordingPlanner:
    """A planner that proposes one feasible walk and remembers whether the stop was offered."""

    def __init__(self):
        self.allow_stop = []

    def propose(self, ctx, n):
        from pipeline.planners.base import Candidate

        self.allow_stop.append(ctx.allow_stop)
        return [Candidate("done", None), Candidate("walk kitchen(11)", parse_action("walk kitchen(11)"))][:n]


def test_the_beam_is_asked_without_the_stop(similarity):
    planner = _RecordingPlanner()
    ep = kitchen_episode(1, "beam")
    synthesize_train([ep], planner, similarity, negatives=3, suboptimal=3, beam=2)
    assert planner.allow_stop and not any(planner.allow_stop)


KINDS = {
    "grab_far",
    "grab_hands_full",
    "grab_held",
    "putin_not_holding",
    "putback_not_holding",
    "unknown_id",
    "not_visible",
    "malformed",
    "close_closed",
    "open_open",
    "putin_closed",
    "open_far",
    "putback_far",
    "switchoff_off",
    "repeat_expert",
    "open_unopenable",
    "grab_ungrabbable",
}


def test_every_hard_negative_is_rejected_by_the_simulator():
    """Every hard negative, each one and not one per kind, fails when re-run in the state it was judged in (the
    branch's actions replayed from the expert's state, giving the observation it was judged on); all kinds occur."""
    import random
    from collections import Counter

    checked = Counter()
    for ep in [kitchen_episode(2, "k"), kitchen_episode(2, "t", into="table")]:
        for step in expert_steps(ep, include_final=False):
            negatives = hard_negatives(step.env, step.observation, step.action, random.Random(step.t), 1000)
            for kind, text, judged, done in negatives:
                snap = step.env.state
                for line in done:
                    assert step.env.step(parse_action(line)).executed, (kind, line)
                assert step.env.observe() == judged, kind
                assert not step.env.simulate(text)[0].executed, (kind, text)
                step.env.restore(snap)
                checked[kind] += 1
                if kind == "repeat_expert":  # judged in a branch one step on: the expert action was just done
                    assert done == (text,) and text == short_action(step.action)
    assert KINDS <= set(checked), set(checked)
    assert sum(checked.values()) > len(checked)  # several of some kinds: every one was re-run


def test_perturbations_cover_every_kind():
    import random

    seen = set()
    for ep in [kitchen_episode(2, "k"), kitchen_episode(2, "t", into="table")]:
        for step in expert_steps(ep, include_final=False):
            seen |= {
                kind for kind, _, _ in perturbations(step.env, step.observation, step.action, random.Random(step.t))
            }
    assert KINDS <= seen, seen


def test_open_with_both_hands_full_is_a_rejected_negative():
    """Holding two plates beside the closed microwave: `open` of a closed container within reach is proposed as
    a negative and the simulator refuses it."""
    import random

    ep = kitchen_episode(2, "hands")
    env, _ = ep.make_env()
    for line in [
        "[WALK] <dining_room> (201)",
        "[WALK] <plate> (901)",
        "[GRAB] <plate> (901)",
        "[GRAB] <plate> (902)",
        "[WALK] <microwave> (297)",
    ]:
        assert env.step(parse_action(line)).executed, line
    obs = env.observe()
    assert len(obs.holding) == 2
    perts = {
        kind: (text, branch)
        for kind, text, branch in perturbations(env, obs, parse_action("[OPEN] <microwave> (297)"), random.Random(0))
    }
    text, branch = perts["open_hands_full"]
    target = parse_action(text).args[0][1]
    assert text.startswith("open ") and target in obs.reach and "CLOSED" in obs.by_id()[target].states
    assert branch is None  # the hands are full in the current state
    result, _ = env.simulate(text)
    assert not result.executed and "free hand" in result.message


def test_suboptimal_rows_are_feasible_in_the_simulator(data):
    eps, (df, _) = data
    by_id = {e.episode_id: e for e in eps}
    checked = 0
    for ep in eps:
        for step in expert_steps(by_id[ep.episode_id], include_final=False):
            prefix = render_critic_input(ep.goal_text, step.observation, step.history, "", ep.goal_classes())
            rows = df[
                (df.episode_id == ep.episode_id) & (df.kind == "suboptimal") & (df.action != "done")
            ]  # stop: always feasible
            for _, r in rows.iterrows():
                if r.text.startswith(prefix.rsplit(" || action: ", 1)[0] + " || action: "):
                    assert step.env.is_feasible(parse_action(r.action)), r.action
                    checked += 1
    assert checked > 0


def test_similarity_orders_actions(similarity):
    expert = natural(Action("PUTIN", (("plate", 1), ("microwave", 2))))
    sims = similarity(
        expert, [natural(Action("PUTIN", (("plate", 1), ("sink", 3)))), natural(Action("WALK", (("bathroom", 4),)))]
    )
    assert sims[0] > sims[1]


def test_repeat_expert_is_always_kept_and_judged_one_step_on():
    """With room for one negative, a state whose expert action can be repeated gives `repeat_expert`: the same
    text as the expert row, judged after the expert action ran (its history ends with it), refused there."""
    import random

    ep = kitchen_episode(1, "rep")
    for step in expert_steps(ep, include_final=False):
        if step.action.verb == "WALK":
            continue
        ((kind, text, judged, done),) = hard_negatives(step.env, step.observation, step.action, random.Random(0), 1)
        assert kind == "repeat_expert" and text == short_action(step.action) and done == (text,)
        snap = step.env.state
        step.env.step(step.action)
        assert not step.env.simulate(text)[0].executed
        step.env.restore(snap)


def test_taking_back_what_was_just_put_is_a_feasible_row_at_the_floor(similarity):
    """After each expert put that the plan keeps, grabbing the plate back (now, and after walking to it) and
    walking to it are suboptimal rows scored 3; each executes in the state it was judged in."""
    from pipeline.critics.synthesis import undo_candidates

    ep = kitchen_episode(2, "undo", into="table")
    df, _ = synthesize_train([ep], None, similarity, negatives=0, suboptimal=2, beam=0)
    undo = df[df.perturbation.str.startswith("undo_")]
    # two puts, the second one ending the episode (no state after it): grab now, walk, grab after the walk
    assert sorted(undo.perturbation) == ["undo_grab"] * 2 + ["undo_walk"]
    assert (undo.score == 3.0).all() and (undo.feasible == 1).all() and (undo.kind == "suboptimal").all()
    assert set(undo.action) == {"grab plate(901)", "walk plate(901)"}
    # no row scores the same text at the same state twice (the similarity pool skips them)
    assert not df.duplicated(["text"]).any()
    for step in expert_steps(ep, include_final=True):  # one env, stepped along: use each step before the next
        found = undo_candidates(
            step.env, step.observation, step.history, [parse_action(p) for p in ep.expert_plan[step.t :]]
        )
        if step.history and step.history[-1].startswith("putback"):
            assert [p for p, *_ in found] == ["undo_grab", "undo_walk", "undo_grab"]
            for _, action, judged, done in found:
                snap = step.env.state
                for d in done:
                    assert step.env.step(d).executed
                assert step.env.observe() == judged and step.env.step(action).executed
                step.env.restore(snap)
            # a plan that grabs the plate again later: taking it back is no undo then
            regrab = [Action("GRAB", (parse_action(step.history[-1]).args[0],))]
            assert undo_candidates(step.env, step.observation, step.history, regrab) == []
        else:
            assert found == []


def test_each_row_has_one_label_the_papers(data):
    """The rows carry the simulator's verdict and the paper's label (`score`) and no other label column; the
    frame is what the critics' training reads."""
    from pipeline.critics.synthesis import COLUMNS
    from pipeline.critics.training import check_frame

    _, (df, _) = data
    assert list(df.columns) == COLUMNS
    assert COLUMNS == ["text", "feasible", "score", "kind", "perturbation", "episode_id", "split", "action"]
    check_frame(df, "synthesized rows")
    assert df.score.between(0, 10).all() and not df.isna().any().any()
