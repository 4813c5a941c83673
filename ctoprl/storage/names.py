"""The run folder's file and folder names, defined once (README "What a run writes"):
every module that writes or reads a run folder names its files from here."""

from __future__ import annotations

CONFIG_FILE = "config.json"      # the run's config, versions, hardware, variant
STATUS_FILE = "status.json"      # its state, env step, pid, last evaluation
EVALS_FILE = "evals.csv"         # one row per evaluation
EPISODES_FILE = "episodes.csv"   # one row per training episode (the controller's columns)
TRAIN_FILE = "train.csv"         # one row per log interval
FINAL_MODEL = "final_model.pt"   # the networks at the end (or where a hook stopped)
BEST_MODEL = "best_model.pt"     # --save-best: the networks of the best evaluation
CURVE_PLOT = "learning_curve.png"
BETA_PLOT = "beta.png"
TB_DIR = "tb"                    # TensorBoard's events
CHECKPOINT_DIR = "checkpoints"   # step_<t>.pt and replay_<a>-<b>.pt
WANDB_ID_FILE = "wandb_run.json"  # the id of the run's W&B copy, for a resume
MANIFEST = "run.json"            # a multi-agent --out folder's layout of stacks
