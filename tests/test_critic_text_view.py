"""scripts/critic_text_view.py: the critics' "see:" list cut to the goal's objects and the places they are in or on."""

import importlib.util
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location(
    "critic_text_view", Path(__file__).resolve().parents[1] / "scripts" / "critic_text_view.py"
)
view = importlib.util.module_from_spec(spec)
spec.loader.exec_module(view)

ROW = (
    "goal: put 1 juice inside the freezer(126) | rooms: kitchen(11) | room: kitchen(11) | holding: nothing | "
    "see: light(73)[on] kitchen_counter(122)[closed] freezer(126)[closed,off] toaster(132)[off,on kitchen_counter(122)]"
    " juice(312)[in kitchen_counter(122),grabbable] | history: none"
    " || action: open freezer(126) | now: freezer(126)[closed,near]"
)


def test_keeps_goal_objects_and_their_places_only():
    out = view.rewrite(ROW, {"juice", "freezer"})
    state, _, candidate = out.partition(view.ACTION_SEP)
    see = [p for p in state.split(" | ") if p.startswith("see: ")][0]
    assert (
        see
        == "see: kitchen_counter(122)[closed] freezer(126)[closed,off] juice(312)[in kitchen_counter(122),grabbable]"
    )
    assert candidate == "open freezer(126) | now: freezer(126)[closed,near]"
    assert state.startswith("goal: put 1 juice inside the freezer(126) | rooms: kitchen(11) |")
    assert state.endswith("| history: none")


def test_a_place_of_a_non_goal_object_is_not_kept():
    out = view.rewrite(ROW, {"freezer"})
    assert "kitchen_counter(122)" not in out.partition(view.ACTION_SEP)[0]
    assert "toaster" not in out


def test_text_without_a_see_part_is_refused():
    with pytest.raises(ValueError, match="see:"):
        view.rewrite("goal: x | history: none || action: walk kitchen(11)", {"x"})
