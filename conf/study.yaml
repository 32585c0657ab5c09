# Run one of the paper's experiments end to end: collect -> train -> evaluate -> its table.
#   python -m diffusion_framework.studies study=table1_small          # CPU-small: runs on 2 cores
#   python -m diffusion_framework.studies study=table1                # the paper's sizes (a GPU)
#   python -m diffusion_framework.studies study=camera_placement_small dry_run=true   # the commands only
#   python -m diffusion_framework.studies study=table1_small 'study.tasks=[pick_place]'
# Re-running a study resumes it; studies at one scale share their buffers and runs.
defaults:
  - study: ???
  - _self_

name: ${hydra:runtime.choices.study}
root: outputs/study_${study.scale.name}   # runs/, logs/, done/, stages.jsonl and <name>.md
data_root: data                           # buffers: <data_root>/study_<scale>/<task>[_<camera>]_<n>demos.zarr
dry_run: false                            # print the stages' commands, run nothing

hydra:
  run:
    dir: ${root}
  output_subdir: .hydra_${name}
  job:
    name: ${name}
    chdir: false
