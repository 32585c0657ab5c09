# Simulated panel: each evaluator judges from the task's success predicate and errs with
# its own probability; votes are seeded per (seed, evaluator, trial), so reruns are identical.
kind: sim
seed: 0
error_rate: 0.05      # every evaluator's chance of voting against the predicate
error_rates: {}       # per-evaluator overrides, e.g. {evaluator_3: 0.2}
