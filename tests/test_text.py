"""The critics' candidate annotation (`candidate_now`) reads the facts a precondition needs off the observation."""

from pipeline.env.observation import ObjectView, Observation
from pipeline.text import candidate_now, candidate_text, render_critic_input, render_state
from pipeline.critics.encoding import split_state_action

OBS = Observation(
    room=("kitchen", 11),
    rooms=(("kitchen", 11), ("bedroom", 12)),
    objects=(ObjectView(127, "cupboard", ("OPEN",)), ObjectView(128, "fridge", ("CLOSED",)), ObjectView(6, "cup")),
    holding=(("plate", 5),),
    close=frozenset({127}),
)


def test_each_argument_tagged_as_seen_now():
    assert candidate_now(OBS, "open cupboard(127)") == "cupboard(127)[open,near]"
    assert candidate_now(OBS, "grab plate(5)") == "plate(5)[held]"
    assert candidate_now(OBS, "putin plate(5) fridge(128)") == "plate(5)[held] fridge(128)[closed,far]"
    assert candidate_now(OBS, "walk bedroom(12)") == "bedroom(12)[room]"
    assert candidate_now(OBS, "walk kitchen(11)") == "kitchen(11)[room,here]"
    assert candidate_now(OBS, "grab cup(99)") == "cup(99)[unseen]"
    assert candidate_now(OBS, "grab cup(6)") == "cup(6)[far]"


def test_near_is_the_simulators_reach_not_only_the_agents_close_edges():
    from dataclasses import replace

    reach = replace(OBS, within_reach=frozenset({127, 6}))  # the cup sits on something the agent is close to
    assert candidate_now(reach, "grab cup(6)") == "cup(6)[near]"
    # the planner's state text says the same (one fact, one meaning, for planner and critics)
    assert "cup(6)[near" in render_state("g", reach, [], {"cup"})
    assert "cup(6)[near" not in render_state("g", OBS, [], {"cup"})


def test_state_text_names_affordances_and_full_hands_as_the_critic_text_does():
    from dataclasses import replace

    obs = replace(
        OBS,
        objects=(
            ObjectView(127, "cupboard", ("OPEN",), affords=frozenset({"CAN_OPEN"})),  # open: openable is implied
            ObjectView(128, "stove", affords=frozenset({"CAN_OPEN", "HAS_SWITCH"})),  # no state shown: both tagged
            ObjectView(6, "cup", affords=frozenset({"GRABBABLE"})),
            ObjectView(130, "kitchencounter", affords=frozenset()),
        ),
        holding=(("plate", 5), ("fork", 7)),
    )
    text = render_state("g", obs, [], {"cup", "kitchencounter", "stove"})
    assert "cupboard(127)[open,near]" in text
    assert "stove(128)[openable,switchable]" in text
    assert "cup(6)[grabbable]" in text
    assert "kitchencounter(130) " in text + " "  # affords nothing: no tag
    assert "holding: plate(5) fork(7) (hands full)" in text
    assert "(hands full)" not in render_state("g", OBS, [], {"cup"})


def test_text_that_is_not_an_action_gets_no_annotation():
    assert candidate_now(OBS, "close cup") == ""  # no id and no observation to resolve it: unparsable
    text = render_critic_input("goal: g", OBS, [], "__import__('os')")
    assert text.endswith(" || action: __import__('os')")


def test_annotation_is_inside_the_pooled_action_part():
    text = render_critic_input("put 1 plate inside the fridge(128)", OBS, ["grab plate(5)"], "open cupboard(127)")
    state, action = split_state_action(text)
    assert action == "action: open cupboard 127 | now: cupboard 127[open,near]"
    assert "now:" not in state


def test_candidate_text_round_trip():
    for action in ("open cupboard(127)", "close cup", "grab ((cup"):
        assert candidate_text(render_critic_input("g", OBS, [], action)) == action


def test_a_verb_the_object_does_not_afford_a_put_of_what_is_not_held_and_full_hands_are_named():
    from dataclasses import replace

    obs = replace(
        OBS,
        objects=OBS.objects
        + (
            ObjectView(130, "kitchencounter", affords=frozenset()),
            ObjectView(131, "fridge", affords=frozenset({"CAN_OPEN"})),
        ),
    )
    assert candidate_now(obs, "grab kitchencounter(130)") == "kitchencounter(130)[far,cannot grab]"
    assert candidate_now(obs, "open kitchencounter(130)") == "kitchencounter(130)[far,cannot open]"
    assert candidate_now(obs, "open fridge(131)") == "fridge(131)[far]"
    assert candidate_now(obs, "walk kitchencounter(130)") == "kitchencounter(130)[far]"  # a walk needs none
    assert candidate_now(obs, "open bedroom(12)") == "bedroom(12)[room,cannot open]"
    assert candidate_now(obs, "grab cup(6)") == "cup(6)[far]"  # affordances not known: no tag
    assert candidate_now(obs, "putback cup(6) kitchencounter(130)") == "cup(6)[far,not held] kitchencounter(130)[far]"
    full = replace(obs, holding=(("plate", 5), ("cup", 7)))
    assert candidate_now(full, "open cupboard(127)") == "cupboard(127)[open,near]; hands full"
    assert candidate_now(obs, "open cupboard(127)") == "cupboard(127)[open,near]"  # one hand is free
