# python collect.py env=sim task=pick_place teleop=scripted operator=alice n_episodes=100
# human path: teleop=keyboard; another global camera placement: camera@env.cameras=sim_side|sim_left|sim_low
# The settings (operator, n_episodes, start_case, seed, max_attempts, ...), their defaults and ranges:
# diffusion_framework/env/collection.py (CollectConfig).
defaults:
  - /schema/main/collect@_here_
  - env: sim
  - task: pick_place
  - teleop: scripted
  - _self_

hydra:
  run:
    dir: outputs/collect/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
