"""ACT (Action Chunking with Transformers, Zhao et al. 2023): the baseline policy family ``act``.

A CVAE whose encoder reads proprioception and the demonstrated action chunk into a latent
style variable (z = 0 at inference), and a transformer over ResNet image tokens, proprioception
and the latent that decodes a whole action chunk from learned queries; temporal ensembling or
plain chunk execution at run time. Registered in ``skills.families``; trained by
``robomatch train --policy act``; a skill directory with ``"kind": "act"`` loads through
``skills.act.skill.load_skill``.
"""
