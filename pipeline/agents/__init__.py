"""Agents: DDCG (Algorithm 1 / Eq. 3), its ablations and the Table 2 baselines, all on the Planner interface
(`registry.make_agent` builds one by method name); `rollout` is the one place where an agent and the
environment meet. Nothing is imported here, so a stage that runs one agent depends on that agent's modules only."""
