"""PVE-DP: Diffusion Policy + end-effector IMU quaternions + FE-EMA (wavelet + attention) visual features.

Public API (import the modules; this package imports nothing heavy by itself):

- ``config.preset("paper" | "cpu-small" | "tiny") -> PVEDPConfig``; flags ``fe_ema`` and ``quat``
  (both off = plain Diffusion Policy from the same code).
- ``model.PVEDPModel(cfg)``: the network; ``cost.cost_table(preset)``: params / GFLOPs of DP,
  DP + FE-EMA, DP + FE-EMA + quat.
- ``checkpoint.save_checkpoint / load_checkpoint``: safetensors + JSON, never pickle.
- ``policy.PVEDPPolicy(model, normalizer, device=, num_threads=, compile=, background=)``: a
  ``skills.base.Policy``.
- ``skill.load_skill(directory) -> Skill``, ``family.configure(preset, overrides)`` and
  ``train.train(...)``: the ``pvedp`` policy family's three functions (``skills.families``).
- Data, evaluation and checkers are shared by every family: ``skills.data``, ``skills.evaluate``,
  ``skills.learned_checker``; CLI ``robomatch train`` / ``robomatch eval``.
"""
