"""Agents behind one interface: decide(observation) -> Decision."""

from policies.agents.base import Agent, Decision, valid_primitives
from policies.agents.heuristic import HeuristicAgent
from policies.agents.random_agent import RandomAgent

BASELINES = {"random": RandomAgent, "heuristic": HeuristicAgent}

__all__ = ["Agent", "Decision", "valid_primitives", "RandomAgent", "HeuristicAgent", "BASELINES"]
