# python collect.py env=sim task=pick_place teleop=scripted operator=alice n_episodes=100
# human path: teleop=keyboard; another global camera placement: camera@env.cameras=sim_side|sim_left|sim_low
defaults:
  - env: sim
  - task: pick_place
  - teleop: scripted
  - _self_

operator: ???             # who teleoperates; stored with every episode
arranger: null            # who arranges each case (stored with every episode); null: the operator (the sim: sim)
n_episodes: 10            # episodes to SAVE (discarded ones are retried on the same case)
start_case: 0             # cases cycle start_case, start_case+1, ... modulo task.n_cases
seed: 0                   # episode seeds (the scene's jitter, the expert's variation) derive from it
max_attempts: null        # give up after this many episodes (null: 3 * n_episodes + 10)
dataset_path: ${task.dataset_path}
progress: true

hydra:
  run:
    dir: outputs/collect/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
