# The task's scripted expert (simulation only): reads true object poses, seeded human-like variation.
type: scripted
seed: 0
discard_failed: true      # episodes that fail the task's success predicate are not saved
