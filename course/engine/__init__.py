"""What the commands run: the training engine, the two trainers and the ``course sfm`` job.

- ``loop``: the one training loop (budget, learning rate, progress, checkpoints, guards);
- ``nerf_train``, ``scnerf_train``: the NeRF and self-calibrating NeRF trainers, each a
  step and a state on that loop;
- ``nerf_config``: the presets; ``occupancy``: the empty-space grid;
- ``sfm_command``, ``match_noise``: ``course sfm``.
"""
