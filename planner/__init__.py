"""rnnplan planner core: pure, batched, differentiable PyTorch.

Never imports libsumo, traci, sumolib or matplotlib: everything the simulator
side hands in arrives as a :class:`planner.scene.Scene`.
"""

from planner.scene import Scene

__all__ = ["Scene"]
