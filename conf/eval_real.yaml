# Evaluate every checkpoint of a training run and score it by the Voting Positive Rate.
#   python eval_real.py env=sim run_dir=outputs/train/pick_place/res18_transformer/<time>
#   python eval_real.py run_dir=<run> 'checkpoints=[<run>/checkpoints/epoch=0300.ckpt]' n_trials=10
#   python eval_real.py env=real ballot=terminal run_dir=<run> 'evaluators=[ann,bob,cy,dee]'
#   python eval_real.py env=sim run_dir=<run> heldout_trials=5 case_seed=1   # + held-out trials, other layouts
#   python eval_real.py env=sim run_dir=<run> task=basketball eval_dir=<run>/eval_basketball   # a multi-task
#     policy on another of its tasks (its cameras, image size and action must be the policy's)
#   python eval_real.py env=sim run_dir=<run> workers=2   # trials in 2 processes, same results as workers=1
#   python eval_real.py env=sim run_dir=<run> logging.mode=online logging.max_videos=8   # shared on wandb (default: offline)
#   python eval_real.py env=sim run_dir=<run> rollout.inference_s=measured env.latency.robot_action_s=0.1 \
#     'env.cameras.latency_s={camera_0:0.1,camera_1:0.1}'      # as on hardware: latencies charged to the sim
# Re-running the same command resumes after the last complete trial (held-out ones too).
# The settings (run_dir, n_trials, evaluators, heldout_trials, workers, ...), their defaults and ranges:
# diffusion_framework/eval/evaluate.py (EvalRealConfig).
defaults:
  - /schema/main/eval_real@_here_
  - env: sim
  - ballot: sim
  - task: null                        # null: the policy's own task (from its policy file)
  - /schema/eval/policy@policy        # weights, sampler, precision, compile: diffusion_framework/eval/evaluate.py (EvalPolicyConfig)
  - /schema/eval/rollout@rollout      # time limit, latency, timing, video: diffusion_framework/eval/rollout.py (RolloutConfig)
  - /schema/eval/logging@logging      # wandb (offline | online | disabled), videos: eval/wandb_report.py (EvalLoggingConfig)
  - _self_

hydra:
  run:
    dir: ${eval_dir}
  output_subdir: .hydra_eval
  job:
    chdir: false
