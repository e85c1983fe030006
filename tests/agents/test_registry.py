"""make_agent reads which critics a method needs from pipeline.critics.base.CRITICS (each entry's `agents`)."""

import pytest
from agent_fakes import ScriptedPlanner, TableQuality, ev_params

from pipeline.agents.registry import METHODS, make_agent
from pipeline.critics.base import CRITICS, reads


def _used(agent) -> list:
    """The learned critics an agent holds (DDCG's and its variants' C_F and C_Q, DGAP's discriminator)."""
    return [c for c in (getattr(agent, a, None) for a in ("cf", "cq", "disc")) if c is not None]


@pytest.mark.parametrize("method", METHODS)
def test_a_method_takes_the_critics_the_registry_names_and_fails_without_one(method):
    critics = {name: TableQuality() for name in reads(method)}
    agent = make_agent(method, ScriptedPlanner(), critics, ev_params(), tau=7.0, beta=1.0)
    assert all(any(c is u for u in _used(agent)) for c in critics.values()), (method, critics)
    if hasattr(agent, "use_cf"):
        assert (agent.use_cf, agent.use_cq) == (agent.cf is not None, agent.cq is not None) or "oracle" in method
    for name in reads(method):
        with pytest.raises(ValueError, match=f"needs critics\\[{name!r}\\]"):
            make_agent(
                method,
                ScriptedPlanner(),
                {k: v for k, v in critics.items() if k != name},
                ev_params(),
                tau=7.0,
                beta=1.0,
            )


def test_a_critic_is_found_under_its_aliases():
    for s in CRITICS.values():
        for key in s.aliases:
            mine = TableQuality()
            critics = {n: TableQuality() for n in reads(s.agents[0]) if n != s.name}
            agent = make_agent(s.agents[0], ScriptedPlanner(), {**critics, key: mine}, ev_params(), tau=7.0, beta=1.0)
            assert any(u is mine for u in _used(agent)), (s.name, key)
