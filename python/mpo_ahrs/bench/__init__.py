"""Benchmarks: accuracy on the BROAD trials against the peer libraries (with TAGP tuning on Dask),
and throughput. The command line is ``mpo-ahrs bench broad FOLDER`` and ``mpo-ahrs bench speed``.

Modules: ``trials`` (loading, selection, groups), ``metric`` (the official metric), ``conventions``
(the peers' earth frames to NED), ``algorithms`` (ours and the peers, run on a trial), ``runner``
(cached jobs on Dask), ``tagp`` (the sweeps), ``speed``, ``report`` and ``cli``.
"""

from .algorithms import ALGORITHMS, OURS, PEERS, run
from .cli import register_cli, run_broad
from .metric import errors_deg, group_table, objective, trial_rmse
from .runner import Executor, Job
from .tagp import search, sweep_for
from .trials import Trial, find_trials, load_trial

__all__ = ["ALGORITHMS", "OURS", "PEERS", "run", "register_cli", "run_broad", "errors_deg", "group_table",
           "objective", "trial_rmse", "Executor", "Job", "search", "sweep_for", "Trial", "find_trials", "load_trial"]
