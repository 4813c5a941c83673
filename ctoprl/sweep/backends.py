"""Where a sweep's stacks run: worker processes on this machine (the one local executor of
:mod:`ctoprl.runs.executor`, which ``ctoprl train`` uses too), or tasks on a Ray cluster;
both behind one interface (``resources()``, ``run(plan, events)`` returning the stop
signal received, ``close()``)."""

from __future__ import annotations

import contextlib
import os
import socket
from typing import Any

from ..config import ConfigError
from ..process import signals
from ..runs.executor import LocalExecutor
from ..runs.progress import status_report
from ..runs.workers import SWEEP_WORKER, one_line, stack_task
from .plan import Plan, Resources
from .progress import SweepProgress

STOP_WAIT_S = 60.0  # how long a stopped sweep waits for its workers to write their status
STATUS_POLL_S = 2.0  # how often the Ray driver reads its tasks' status files


class LocalBackend:
    """Worker processes on this machine: the one local executor
    (:class:`ctoprl.runs.executor.LocalExecutor`) with the sweep's worker options."""

    name = "local"

    def resources(self) -> Resources:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:
            cores = os.cpu_count() or 1
        return Resources("local", cores)

    def run(self, plan: Plan, events: SweepProgress) -> int | None:
        """Each planned stack in a fresh worker process, ``plan.workers`` at once; the stop
        signal received, if any."""
        return LocalExecutor(plan.workers, SWEEP_WORKER, STOP_WAIT_S).run(plan.jobs, events)


def token_refusal(where: str, reason: str) -> str:
    """The one line for a cluster that refused us for its authentication token (Ray >= 2.52
    clusters require one by default from 2.61). ctoprl never turns authentication off."""
    wrong = "InvalidAuthToken" in reason or "incorrect" in reason
    problem = ("rejected this machine's authentication token" if wrong else
               "requires an authentication token and this machine has none")
    return (f"the Ray cluster {where} {problem}: copy the head's token (`ray get-auth-token` "
            "on the head node) to ~/.ray/auth_token here, or point RAY_AUTH_TOKEN_PATH at a "
            "file holding it")


class RayBackend:
    name = "ray"

    def __init__(self, address: str | None):
        try:
            import ray  # the optional extra ctoprl[ray]
        except ImportError:
            raise ConfigError("--backend ray needs Ray: pip install 'ctoprl[ray]'") from None
        self.ray = ray
        self.address = address

    def connect(self) -> None:
        ray = self.ray
        if ray.is_initialized():
            return
        kwargs: dict[str, Any] = {"logging_level": "WARNING", "log_to_driver": True}
        self._check_reachable()
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(include_dashboard=False, **kwargs)
        except Exception as exc:  # noqa: BLE001 - any connection problem is one line
            where = f"at {self.address!r}" if self.address else "(local)"
            if type(exc).__name__ == "AuthenticationError":
                raise ConfigError(token_refusal(where, str(exc))) from None
            raise ConfigError(f"cannot connect to the Ray cluster {where}: "
                              f"{one_line(exc)}") from None

    def _check_reachable(self, timeout: float = 5.0) -> None:
        """A head that does not answer makes ``ray.init`` retry for minutes: fail fast."""
        host, sep, port = (self.address or "").rpartition(":")
        if not sep or not port.isdigit() or "://" in self.address:
            return  # "auto", ray://..., or RAY_ADDRESS: left to Ray
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
        except OSError as exc:
            raise ConfigError(f"cannot reach the Ray cluster at {self.address!r}: "
                              f"{exc.strerror or exc} (is `ray start --head` running "
                              "there?)") from None

    def resources(self) -> Resources:
        self.connect()
        total = self.ray.cluster_resources()
        nodes = [n for n in self.ray.nodes() if n.get("Alive")]
        node_cpus = max((int(n.get("Resources", {}).get("CPU", 0)) for n in nodes), default=0)
        cpus = int(total.get("CPU", 0))
        if cpus < 1:
            raise ConfigError("the Ray cluster has no CPUs")
        note = f", {len(nodes)} node(s)"
        return Resources("ray", cpus, float(total.get("GPU", 0)), node_cpus, note)

    def run(self, plan: Plan, events: SweepProgress) -> int | None:
        """Each planned stack as one Ray task, ``plan.workers`` at once; the stop signal
        received, if any. The tasks' progress is read from their runs' status.json (a
        worker on another node shares no memory with this driver)."""
        jobs, workers, gpus_per_job = plan.jobs, plan.workers, plan.gpus_per_job
        ray = self.ray
        task = ray.remote(stack_task)
        pending = list(range(len(jobs)))
        refs: dict[Any, int] = {}
        # stop signals are recorded by the caller (the sweep's _execute)
        while (pending or refs) and signals.requested() is None:
            while pending and len(refs) < workers:
                i = pending.pop(0)
                sj = jobs[i]
                options: dict[str, Any] = {"num_cpus": sj.threads, "max_retries": 0,
                                           "name": f"ctoprl {sj.label}"}
                if gpus_per_job:
                    options["num_gpus"] = gpus_per_job
                refs[task.options(**options).remote(sj)] = i
                events.started(i)
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=STATUS_POLL_S)
            for ref in ready:
                i = refs.pop(ref)
                events.finished(i, *self._result(ref))
            for i in refs.values():
                events.report(i, *status_report(jobs[i]))
            events.poll()
        stop = signals.requested()
        if stop is not None:
            self._cancel(refs, events)
        return stop

    def _cancel(self, refs: dict[Any, int], events: SweepProgress) -> None:
        ray = self.ray
        events.stopping(len(refs))
        # ray.cancel simulates a SIGINT in the task's main thread: a stack that trains
        # records it and stops after a checkpoint of its env step (ctoprl.process.signals).
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref)
        with contextlib.suppress(Exception):
            ray.wait(list(refs), num_returns=len(refs), timeout=STOP_WAIT_S)
        for i in refs.values():
            events.finished(i, "stopped", None)

    def _result(self, ref) -> tuple[str, Any]:
        try:
            return self.ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - a crashed worker or a lost node
            cause = getattr(exc, "cause", None)
            return "error", (one_line(cause if isinstance(cause, BaseException) else exc), None)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ray.shutdown()
