"""DDCG: Decoupled Dual-Critic Guidance, reproduced on VirtualHome's symbolic simulator.

The library behind the DVC stages: environment, tasks, planners, critics, agents,
evaluation and reports. No argv, no params.yaml and no hard-coded paths in here.
"""
