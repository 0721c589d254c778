"""How a trained planner runs fast at batch 1: compiled ahead of time (AOTInductor), frozen TorchScript, ONNX.

The model and the policies (:mod:`planner.model`, :mod:`planner.modes`) never import this package: it
imports them, compiles them and checks the result against their eager plans.

- :mod:`planner.runtime.compiled`: the network's plan and the default planner's whole step
  (:class:`planner.modes.ModeStep`) as shared libraries cached per network and machine
  (``rnnplan compile``), and :func:`~planner.runtime.compiled.fast_plan`, the fastest path there is;
- :mod:`planner.runtime.onnx_plan`: the network's ONNX graph through onnxruntime (``--runtime onnx``).
"""
