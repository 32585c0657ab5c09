"""The paper's experiments, each one command: collect -> train -> evaluate -> its table.

    python -m diffusion_framework.studies study=table1_small        # CPU-small, runs here
    python -m diffusion_framework.studies study=table1              # the paper's sizes (a GPU)

A study (conf/study/) lists the buffers it needs, the trainings and the evaluations; `Runner` runs
each as the same `collect.py` / `train.py` / `eval_real.py` command a person would type (printed,
logged, resumable), and the study turns the evaluations' summaries into its table.
"""
