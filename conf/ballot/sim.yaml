# Simulated panel: each evaluator judges from the task's success predicate and errs with
# its own probability; votes are seeded per (seed, evaluator, trial), so reruns are identical.
# Knobs and defaults: diffusion_framework/eval/ballot.py (SimBallotConfig).
defaults:
  - /schema/ballot/sim@_here_
  - _self_
