"""Agents by method name, as params.yaml's evaluation.methods lists them."""

from __future__ import annotations

from pipeline.agents.base import Agent
from pipeline.agents.baselines import DGAPAgent, InnerMonologueAgent, MLDTAgent
from pipeline.agents.ddcg import DDCGAgent
from pipeline.agents.lid import LIDAgent
from pipeline.agents.lid_checked import LIDCheckedAgent
from pipeline.agents.open_loop import ProgPromptAgent, TreePlannerAgent
from pipeline.agents.oracle import ORACLE_METHODS, OracleDDCGAgent
from pipeline.critics.base import CRITICS, reads

METHODS = (
    "lid",
    "lid_checked",  # LID as its authors evaluated it: a precondition check and resampling before sending
    "inner_monologue",
    "dgap",
    "progprompt",
    "tree_planner",
    "mldt",
    "ddcg",
    "ddcg_no_cf",
    "ddcg_no_cq",
    "ddcg_no_sim",
    "ddcg_oracle",  # ours, an upper bound: the simulator's verdict as C_F, the progress label as C_Q
    "ddcg_oracle_cf",  # ours: the oracle as C_F, the learned C_Q
    "ddcg_oracle_cq",  # ours: the learned C_F, the oracle as C_Q
)
OPEN_LOOP = ("progprompt", "tree_planner")  # whole programs first; under `local` the program writer writes them
# methods whose proposal round's width is planner.num_candidates (besides ddcg*), which has no default here
NEEDS_N_CANDIDATES = ("dgap", "tree_planner")


def _critic(critics: dict, name: str, method: str):
    """critics[name] (or under one of its aliases); an error if `method` needs it (CRITICS' `agents`) and it is
    missing, else None."""
    for k in (name, *CRITICS[name].aliases):
        if critics.get(k) is not None:
            return critics[k]
    if name in reads(method):
        raise ValueError(
            f"method {method!r} needs critics[{name!r}]; got {sorted(k for k, v in critics.items() if v is not None)}"
        )
    return None


def make_agent(
    method: str,
    planner,
    critics: dict | None,
    params,
    *,
    tau: float | None = None,
    beta: float | None = None,
    dgap_threshold: float | None = None,
    n_candidates: int | None = None,
    timeout_s: float | None = None,
    program_writer=None,
    **method_kwargs,
) -> Agent:
    """Build one agent.

    planner: a pipeline.planners.base.Planner. critics: {'feasibility': C_F, 'quality': C_Q, 'dgap': DGAP's
    regressor}, only those the method uses are required (pipeline.critics.base.CRITICS' `agents`: ddcg_oracle
    uses none, ddcg_oracle_cf C_Q only, ddcg_oracle_cq C_F only: the oracle is built here). params: the evaluation
    section (pipeline.config.EvaluationParams) or the whole Params: candidate_budget,
    selection, sim_feedback, feasibility_threshold; planner_timeout_s where present; num_candidates (a proposal
    round's width) from params.planner when the whole Params is given, else n_candidates (no default).
    The candidate budget bounds every guided method's distinct candidates per step: DDCG, its ablations, the
    oracle and DGAP over their rounds, LID with its check over its beam, Inner Monologue after a failure.
    tau, beta (DDCG; DGAP's Eq. 3 uses the same beta) and dgap_threshold (DGAP, default tau) are chosen on
    validation by the caller. Every method ends an episode by base.EPISODE_END.
    program_writer: the `local` backend's (pipeline.planners.program_writer.ProgramWriter), which ProgPrompt and
    Tree-Planner need under that backend: the step policy cannot write a program (it would roll out its own
    next actions on the first observation, which it cannot update). Tree-Planner's sampling, restoring and
    plan count come from the evaluation section. method_kwargs go to the agent's constructor.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    critics = critics or {}
    ev = getattr(params, "evaluation", params)
    if n_candidates is None:  # the planner section's num_candidates when the whole Params is given
        n_candidates = getattr(getattr(params, "planner", None), "num_candidates", None)
    if n_candidates is None and (method in NEEDS_N_CANDIDATES or method.startswith("ddcg")):
        raise ValueError(
            f"{method} needs n_candidates (params.yaml's planner.num_candidates): pass it or the whole Params; "
            "none is assumed"
        )
    n = None if n_candidates is None else int(n_candidates)
    timeout = timeout_s if timeout_s is not None else getattr(ev, "planner_timeout_s", None)
    threshold = dgap_threshold if method == "dgap" and dgap_threshold is not None else tau
    if (method == "dgap" or method.startswith("ddcg")) and (threshold is None or beta is None):
        raise ValueError(
            f"{method} needs {'a threshold (dgap_threshold or tau)' if method == 'dgap' else 'tau'} and beta: "
            "`tune` chooses them (reports/tuning.json); none is assumed"
        )
    tau = None if tau is None else float(tau)
    beta = None if beta is None else float(beta)
    budget = int(ev.candidate_budget)
    guided = dict(
        n_candidates=None if n is None else min(n, budget),
        budget=budget,
        selection=ev.selection,
        sim_feedback=ev.sim_feedback,
        timeout_s=timeout,
    )

    if method == "lid":
        return LIDAgent(planner, timeout_s=timeout, **method_kwargs)
    if method == "lid_checked":
        return LIDCheckedAgent(planner, n_candidates=budget, timeout_s=timeout, **method_kwargs)
    if method == "inner_monologue":
        return InnerMonologueAgent(planner, n_candidates=budget, timeout_s=timeout, **method_kwargs)
    if method == "dgap":
        return DGAPAgent(
            planner,
            _critic(critics, "dgap", method),
            threshold=tau if dgap_threshold is None else dgap_threshold,
            beta=beta,
            **guided,
            **method_kwargs,
        )
    if method in OPEN_LOOP and program_writer is None and getattr(planner, "name", "") == "local":
        raise ValueError(
            f"{method} under the local planner backend needs its program writer (models/program_writer: "
            "`dvc repro train_program_writer`)"
        )
    if method == "progprompt":
        return ProgPromptAgent(planner, writer=program_writer, timeout_s=timeout, **method_kwargs)
    if method == "tree_planner":
        tree = dict(
            n_plans=ev.tree_planner_plans,
            temperature=ev.tree_planner_temperature,
            top_p=ev.tree_planner_top_p,
            restore_on_backtrack=ev.tree_planner_restore,
            decider="planner",  # Tree-Planner's grounded deciding asks the LM at each fork
        )
        return TreePlannerAgent(
            planner, n_candidates=n, writer=program_writer, timeout_s=timeout, **{**tree, **method_kwargs}
        )
    if method == "mldt":
        return MLDTAgent(planner, timeout_s=timeout, **method_kwargs)
    ddcg_kw = dict(tau=tau, beta=beta, feasibility_threshold=ev.feasibility_threshold, **guided, **method_kwargs)
    if method in ORACLE_METHODS:
        oracle_cf, oracle_cq = ORACLE_METHODS[method]
        return OracleDDCGAgent(
            planner,
            method,
            cf=None if oracle_cf else _critic(critics, "feasibility", method),
            cq=None if oracle_cq else _critic(critics, "quality", method),
            **ddcg_kw,
        )
    use_cf, use_cq = "feasibility" in reads(method), "quality" in reads(method)
    if method == "ddcg_no_sim":  # DDCG on the critics' feedback alone: the simulator's failures are not read
        guided["sim_feedback"] = False
    agent = DDCGAgent(
        planner,
        _critic(critics, "feasibility", method),
        _critic(critics, "quality", method),
        tau=tau,
        beta=beta,
        use_cf=use_cf,
        use_cq=use_cq,
        feasibility_threshold=ev.feasibility_threshold,
        **guided,
        **method_kwargs,
    )
    if method == "ddcg_no_sim":
        agent.method = method
    return agent
