# Run one chosen policy on the arm (or the sim), episode after episode, without a vote sweep.
#   python deploy.py env=sim run_dir=outputs/train/pick_place/res18_transformer/<time> n_episodes=10
#     (run_dir: its eval/best.ckpt, the checkpoint eval_real.py chose, else checkpoints/latest.ckpt)
#   python deploy.py env=real policy_path=<run>/eval/best.safetensors arranger=ann supervisor=bob
#   python deploy.py env=sim run_dir=<run> record=true dataset_path=data/pick_place_rollouts.zarr n_episodes=50
# Remote inference (docs/remote_inference.md): the policy on one machine, the arm on another.
#   python deploy.py serve=0.0.0.0:8765 run_dir=<run> policy.device=cuda        # the GPU machine: serve the policy
#   python deploy.py env=real policy_server=ws://<gpu machine>:8765 run_dir=<run> arranger=ann   # the arm's machine
#     (run_dir/policy_path there: a copy of the run or its policy file, read for its config only)
#   python deploy.py env=sim policy_server=ws://127.0.0.1:8765 run_dir=<run> rollout.network_s=measured
#     (rehearse it in the sim: each inference's round trip charged to the simulated clock)
# Keys during an episode (stdin a terminal): g good, b bad (each ends the episode, marked), s stop (then
# mark it on hardware: g, b, or Enter for unknown), p pause/resume (the arm holds), q end it and stop
# deploying; Ctrl-C stops deploying, losing only the episode in flight. In the sim nobody is asked, and
# unmarked episodes (every one, without a terminal) take the task's success predicate (hardware: unknown).
# record=true appends each finished episode (observations, executed actions, predicted chunks, outcome,
# tagged source=policy) to the replay buffer at dataset_path. Each episode: a line of <out_dir>/deploy.jsonl.
# rollout.record_video / rollout.episodes_path are eval_real.yaml's: deploy records with record= and dataset_path=.
# The settings (policy_path, run_dir, n_episodes, cases, record, ...), their defaults and ranges:
# diffusion_framework/eval/deploy.py (DeployConfig).
defaults:
  - /schema/main/deploy@_here_
  - env: sim
  - /schema/eval/policy@policy        # weights, sampler, precision, compile, device: eval/evaluate.py EvalPolicyConfig
  - /schema/eval/rollout@rollout      # time limit, latency, timing: diffusion_framework/eval/rollout.py (RolloutConfig)
  - _self_

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
