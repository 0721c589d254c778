"""``torch.compile`` for the training path, with a fallback to the eager function.

Training spends its time in hundreds of small elementwise ops per step (the
feedback recurrence's 30 steps, the cost over ``(B, T, k)``); Inductor fuses
them into a few C++ loops. Compiling is an optimisation only: where it fails
(no C++ compiler, an unsupported platform) the eager function runs instead,
with one warning. Compiled graphs are specialised to the shapes they see
(``dynamic=False``) and cached on disk by PyTorch: the training step's
graphs take ~1 min to compile the first time on this machine and a few
seconds after.
"""

from __future__ import annotations

import warnings
from typing import Callable

import torch


def compile_or_eager(fn: Callable, what: str) -> Callable:
    """``fn`` compiled by ``torch.compile(dynamic=False)``; ``fn`` itself from the first failure on."""
    compiled = torch.compile(fn, dynamic=False)
    failed: list = []

    def guarded(*args):
        if not failed:
            try:
                return compiled(*args)
            except Exception as e:  # compiling is an optimisation only
                failed.append(e)
                warnings.warn(f"torch.compile of {what} failed ({type(e).__name__}); it runs eagerly")
        return fn(*args)

    return guarded
