# The task's scripted expert (simulation only): reads true object poses, seeded human-like variation.
type: scripted
seed: 0
discard_failed: true      # episodes that fail the task's success predicate are not saved
noise_std_m: 0.0          # > 0: noise injection (DART): executed targets wander this far (m, per axis) off the
                          # expert's path (less on the way down to a grasp, none while the fingers act); the
                          # recorded actions stay the expert's, so the demonstrations show the way back
noise_time_s: 0.8         # how often the injected offset changes course (s)
return_home: true         # false: a demonstration ends once the task is done and the arm has risen clear
                          # of it (as a person presses save), without the way back home
