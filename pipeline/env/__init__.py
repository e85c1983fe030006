"""VirtualHome environment: graphs, actions and their parser, goals, observations."""

import random

from pipeline.env import fast_simulator
from pipeline.env.actions import Action
from pipeline.env.environment import StepResult, VirtualHomeEnv
from pipeline.env.goals import Goal, Predicate
from pipeline.env.parser import ActionParseError, parse_action

# The simulator (imported above) calls random.seed(123) when imported, so every process would draw the same
# "random" port for its Prefect API server and two process-pool workers would hang on one port.
# Nothing draws from the global random without seeding it first: rollouts seed each episode.
random.seed()
fast_simulator.install()  # the same states, faster (tests/env/test_fast_simulator.py; docs/speed.md)

__all__ = ["Action", "ActionParseError", "Goal", "Predicate", "StepResult", "VirtualHomeEnv", "parse_action"]
