"""TD3+BC: TD3 whose actor loss is ``-lambda Q(s, pi(s)) + (pi(s) - a)^2`` on planner demonstrations."""

from sb3_symvd.td3bc.td3bc import TD3BC, TD3BCCnnPolicy

__all__ = ["TD3BC", "TD3BCCnnPolicy"]
