"""make_agent reads which critics a method needs from pipeline.critics.base.CRITICS (each entry's `agents`)."""

import pytest
from tests.agents.agent_fakes import N_CANDIDATES, ScriptedPlanner, TableQuality, ev_params

from pipeline.agents.registry import METHODS, make_agent
from pipeline.critics.base import CRITICS, reads


def _used(agent) -> list:
    """The learned critics an agent holds (DDCG's and its variants' C_F and C_Q, DGAP's discriminator)."""
    return [c for c in (getattr(agent, a, None) for a in ("cf", "cq", "disc")) if c is not None]


@pytest.mark.parametrize("method", METHODS)
def test_a_method_takes_the_critics_the_registry_names_and_fails_without_one(method):
    critics = {name: TableQuality() for name in reads(method)}
    agent = make_agent(method, ScriptedPlanner(), critics, ev_params(), tau=7.0, beta=1.0, n_candidates=N_CANDIDATES)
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
                n_candidates=N_CANDIDATES,
            )


def test_a_critic_is_found_under_its_aliases():
    for s in CRITICS.values():
        for key in s.aliases:
            mine = TableQuality()
            critics = {n: TableQuality() for n in reads(s.agents[0]) if n != s.name}
            agent = make_agent(
                s.agents[0],
                ScriptedPlanner(),
                {**critics, key: mine},
                ev_params(),
                tau=7.0,
                beta=1.0,
                n_candidates=N_CANDIDATES,
            )
            assert any(u is mine for u in _used(agent)), (s.name, key)


# issue 29: every value params.yaml owns reaches the agent from params (none of these is params.yaml's own)
OWN = dict(
    candidate_budget=5,
    selection="sample",
    sim_feedback=False,
    feasibility_threshold=0.7,
    planner_timeout_s=33.0,
    tree_planner_plans=7,
    tree_planner_temperature=0.5,
    tree_planner_top_p=0.9,
    tree_planner_restore=False,
)


@pytest.mark.parametrize("method", METHODS)
def test_make_agent_passes_every_value_params_own(method):
    from pipeline.agents.ddcg import DDCGAgent, GuidedAgent
    from pipeline.agents.open_loop import TreePlannerAgent

    ev = ev_params(**OWN)
    assert all(getattr(ev_params(), k) != v for k, v in OWN.items())  # else the test cannot tell
    critics = {name: TableQuality() for name in reads(method)}
    agent = make_agent(method, ScriptedPlanner(), critics, ev, tau=7.0, beta=1.0, n_candidates=3)
    assert agent.timeout_s == 33.0
    if isinstance(agent, GuidedAgent):
        assert (agent.n, agent.budget, agent.selection) == (3, 5, "sample")
        assert agent.sim_feedback is False
    if isinstance(agent, DDCGAgent):
        assert agent.threshold == 0.7
    if method in ("lid_checked", "inner_monologue"):
        assert agent.n == 5  # the candidate budget
    if isinstance(agent, TreePlannerAgent):
        assert (agent.n_plans, agent.n, agent.temperature, agent.top_p, agent.restore) == (7, 3, 0.5, 0.9, False)


def test_the_agents_have_no_default_for_a_value_params_own():
    import inspect

    from pipeline.agents.baselines import DGAPAgent, InnerMonologueAgent
    from pipeline.agents.ddcg import DDCGAgent, GuidedAgent
    from pipeline.agents.lid_checked import LIDCheckedAgent
    from pipeline.agents.open_loop import TreePlannerAgent

    owned = {
        GuidedAgent: ("n_candidates", "budget", "selection", "sim_feedback"),
        DDCGAgent: ("tau", "beta", "feasibility_threshold"),
        DGAPAgent: ("threshold", "beta"),
        InnerMonologueAgent: ("n_candidates",),
        LIDCheckedAgent: ("n_candidates",),
        TreePlannerAgent: ("n_plans", "n_candidates", "temperature", "top_p", "restore_on_backtrack"),
    }
    for cls, names in owned.items():
        sig = inspect.signature(cls.__init__).parameters
        assert all(sig[n].default is inspect.Parameter.empty for n in names), cls.__name__
    with pytest.raises(ValueError, match="needs n_candidates"):
        make_agent(
            "ddcg",
            ScriptedPlanner(),
            {"feasibility": TableQuality(), "quality": TableQuality()},
            ev_params(),
            tau=7.0,
            beta=1.0,
        )
