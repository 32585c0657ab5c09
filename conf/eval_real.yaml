# Evaluate every checkpoint of a training run and score it by the Voting Positive Rate.
#   python eval_real.py env=sim run_dir=outputs/train/pick_place/resnet18-transformer/<time>
#   python eval_real.py run_dir=<run> 'checkpoints=[<run>/checkpoints/epoch=0300.ckpt]' n_trials=10
#   python eval_real.py env=real ballot=terminal run_dir=<run> 'evaluators=[ann,bob,cy,dee]'
#   python eval_real.py env=sim run_dir=<run> heldout_trials=5 case_seed=1   # + held-out trials, other layouts
#   python eval_real.py env=sim run_dir=<run> workers=2   # trials in 2 processes, same results as workers=1
#   python eval_real.py env=sim run_dir=<run> logging.mode=online logging.max_videos=8   # shared on wandb (default: offline)
#   python eval_real.py env=sim run_dir=<run> rollout.inference_s=measured env.latency.robot_action_s=0.1 \
#     'env.cameras.latency_s={camera_0:0.1,camera_1:0.1}'      # as on hardware: latencies charged to the sim
# Re-running the same command resumes after the last complete trial (held-out ones too).
defaults:
  - env: sim
  - ballot: sim
  - /schema/eval/policy@policy        # weights, sampler, precision, compile: diffusion_framework/eval/evaluate.py (EvalPolicyConfig)
  - /schema/eval/rollout@rollout      # time limit, latency, timing, video: diffusion_framework/eval/rollout.py (RolloutConfig)
  - /schema/eval/logging@logging      # wandb (offline | online | disabled), videos: eval/wandb_report.py (EvalLoggingConfig)
  - _self_

run_dir: ???               # a train.py run dir (its checkpoints/*.ckpt are swept)
checkpoints: null          # instead: a glob or a list of paths/globs (relative to run_dir or cwd)
eval_dir: ${run_dir}/eval   # votes.sqlite, trials/, report.md, best.ckpt
cases: null                # default: every case of the task, e.g. [0, 3]
n_trials: 5                # per case (the paper: 5)
evaluators: [evaluator_1, evaluator_2, evaluator_3, evaluator_4]   # the paper: four
allow_operator_evaluators: false   # evaluators who teleoperated the training data are refused unless true (then recorded)
seed: 0                    # trial seeds derive from (seed, checkpoint, case, trial)
heldout_trials: 0          # per case: the chosen checkpoint again, on seeds no sweep trial used; 0: off
case_seed: null            # sim: draw the cases (layouts) from this seed, not training's task.sim.case_seed
workers: 1                 # >= 1; >1: env=sim trials in that many processes (ballot=sim only), stored in the
                           # serial order, so the results are the same (diffusion_framework/eval/parallel.py)

stop_key: s                # key that ends a trial early (read only when stdin is a terminal); null: none
progress: true

hydra:
  run:
    dir: ${eval_dir}
  output_subdir: .hydra_eval
  job:
    chdir: false
