"""SAC policies with C4-equivariant networks (work in progress: the equivariant actor/critic land next)."""

from stable_baselines3.sac.policies import SACPolicy


class EquiCnnPolicy(SACPolicy):
    """Placeholder with SACPolicy's behaviour until the equivariant actor and critic are committed."""
