# @package _global_
# The paper's demonstration-scaling experiment: PickSmall on 60 demonstrations, PickBig on 120,
# PickBigV2 on 240 (each task's paper.n_demos), drawn from each task's buffer by dataset.max_episodes
# (a seeded subset, not a new buffer), run one after the other:
#   python train.py experiment=demo_scaling encoder=fpn_resnet34 denoiser=transformer
# The buffers must hold at least that many demonstrations: python collect.py task=pick_small n_episodes=60 ...
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      task: pick_small,pick_big,pick_big_v2
dataset:
  max_episodes: ${task.paper.n_demos}
