# The paper's size: 96x96 cameras, every case, each task's paper.n_demos, train.yaml's budget
# (600 epochs, a checkpoint every 50) and eval_real.yaml's sweep (5 trials per case). A GPU's work.
defaults:
  - /schema/study/scale/paper@_here_
  - _self_
name: paper
collect: [teleop.noise_std_m=0.02, teleop.return_home=false]   # the scripted expert, as .ci/demo collects
