"""``ctoprl sweep``: a grid of runs (algorithms x envs x seeds) on this machine or a Ray
cluster.

Every run of the grid gets the same hyperparameters (the ``train`` options, ``--config``
too) and writes ``<out>/<env>/<variant>/seed_<n>/`` (:func:`ctoprl.runs.packing.agent_dir`;
the variant is the algorithm, plus the ``--grid`` values a run reads: :mod:`ctoprl.variants`).

Planning (nothing is written before it is done, and ``--dry-run`` stops after it):

1. The grid is checked (:mod:`.grid`): every algorithm, env id, seed and option, each a
   one-line error.
2. Agents are packed into stacks by :func:`ctoprl.runs.packing.make_jobs` over the
   *whole* grid, and every stack gets a thread count that depends only on the grid,
   ``--processes``, ``--threads`` and the cores (local) or CPUs (Ray cluster) (:mod:`.plan`).
   A rerun therefore packs and threads every agent exactly as the first run did: CPU
   results are deterministic for a fixed thread count, so a rerun, a resume and a Ray run
   reproduce a local run bit for bit.
3. Each run folder is classified by the one resume policy
   (:func:`ctoprl.runs.resume.classify_run`): skip, resume, redo or new; the one rule for
   a stack (:func:`ctoprl.runs.resume.plan_stacks`, as ``train --resume``'s) resumes the
   agents of a stack together from the newest checkpoint step they all hold.
4. A calibration times real updates of each stack kind (:mod:`.estimate`), and a cost
   model turns them into a time per stack and, by longest-first list scheduling over the
   workers, into a wall-time estimate.

Execution (:mod:`.backends`, :mod:`.execute`): ``--backend local`` runs each stack in a
fresh worker process (at most ``--processes`` at once; the local executor of
:mod:`ctoprl.runs.executor`, as ``ctoprl train``'s); ``--backend ray`` submits each
stack as one Ray task that asks for ``num_cpus`` = its threads (and ``--gpus-per-job``
GPUs with ``--device cuda``). Ray workers write the run folders themselves, so the output
folder must be the same path on every node (a shared filesystem); it is made absolute
before it is sent. A worker holds an exclusive lock (``flock``) on ``<run>/.ctoprl.lock``
while it trains a run and the driver one on ``<out>/.ctoprl-sweep.lock``, so two sweeps
never train one run at once. Local workers get SIGTERM when the sweep is stopped or
killed: they checkpoint their current env step and exit.
"""

from .backends import LocalBackend, RayBackend, token_refusal
from .estimate import STARTUP_S, CalibrationRates, calibrate, job_seconds, makespan
from .execute import SweepOptions, run_sweep
from .grid import PRESETS, Grid, GridSpec, build_grid
from .plan import Plan, Resources, make_plan

__all__ = ["PRESETS", "STARTUP_S", "CalibrationRates", "Grid", "GridSpec", "LocalBackend",
           "Plan", "RayBackend", "Resources", "SweepOptions", "build_grid", "calibrate",
           "job_seconds", "make_plan", "makespan", "run_sweep", "token_refusal"]
