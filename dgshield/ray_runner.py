"""The Ray backend of the evaluations: chunks of trials as Ray remote tasks.

``RayRunner`` has the interface of ``dgshield.evaluation``'s local process runner: ``parts(ego,
opponent, on_part)`` gives the ``run`` of ``dgshield.runlog.run_cell`` (it submits one task per
part of the trials and yields ``(positions, result)`` as each ends, in the order they end), and
``close()``. Ray schedules the tasks; the run log, the order of the chunks
(``games.simulate.concatenate_results`` in trial order) and the rows are the evaluation's, so that
a trial depends only on (seed, trial index) whatever ran it.

Where it runs: ``address=None`` starts a Ray instance on this machine with ``workers`` CPUs
(shut down with the process); ``"auto"`` connects to the cluster that ``ray start`` started on
this machine, any other address (``HOST:PORT``, ``ray://HOST:PORT``) to that cluster, whose nodes
must have this library installed. A process already connected to Ray (``ray.init`` called
before) keeps that connection. Environment variables ``DGSHIELD_*`` (e.g. the checkpoint
overrides of ``dgshield table2 --checkpoint``) travel with each task.

Ray is an optional extra (``pip install -e ".[ray]"``): this module imports it on first use only,
and nothing else of the library imports this module but the evaluation with ``backend="ray"``.
"""

from __future__ import annotations

import os

__all__ = ["RayRunner", "RayNotInstalledError", "require_ray", "INSTALL_HINT"]

INSTALL_HINT = 'pip install -e ".[ray]"'
_ENV_PREFIX = "DGSHIELD_"


class RayNotInstalledError(ImportError):
    """``--backend ray`` without the Ray extra (the CLI prints it as an error, no traceback)."""


def require_ray():
    """The ``ray`` module, or a ``RayNotInstalledError`` that says how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RayNotInstalledError(f"--backend ray: expected the Ray extra to be installed, got "
                                   f"no module 'ray' ({INSTALL_HINT} installs it)") from exc
    if not hasattr(ray, "init"):  # e.g. a folder named ray (Ray's /tmp/ray) on the path
        where = list(getattr(ray, "__path__", [])) or getattr(ray, "__file__", "?")
        raise RayNotInstalledError(f"--backend ray: expected the Ray package, got a module "
                                   f"'ray' without ray.init at {where} (not Ray; "
                                   f"{INSTALL_HINT} installs Ray)")
    return ray


def _connect(ray, address: str | None, workers: int) -> str:
    """Connect (or start a local instance); the rows' ``backend``: ``ray`` for an instance
    started here, else ``ray:GCS_ADDRESS``."""
    import logging

    if ray.is_initialized():
        return f"ray:{ray.get_runtime_context().gcs_address}"
    if address is None:
        # "local": a new instance even where `ray start` left one to join. Its workers run at the
        # driver's priority: Ray starts them at niceness 15 by default (to keep a busy node's
        # raylet responsive), and then any other process on the machine takes their CPU (two
        # tasks shared one core while a niceness-10 job held the other, 2.2x the wall time of
        # --workers 2), which an instance standing in for --workers must not do. A cluster
        # joined by address keeps its own setting.
        ray.init(address="local", num_cpus=int(workers), include_dashboard=False,
                 logging_level=logging.WARNING, _system_config={"worker_niceness": 0})
        return "ray"
    ray.init(address=address, logging_level=logging.WARNING)
    return f"ray:{ray.get_runtime_context().gcs_address}"


def _run_task(env: dict, scenario, ego_item, opp_item, seed, trial_ids, initial, record, shield):
    """One chunk in a Ray worker: the driver's ``DGSHIELD_*`` variables, one BLAS thread."""
    from .evaluation import _run_chunk
    from .threads import limit_blas_threads

    for name in [k for k in os.environ if k.startswith(_ENV_PREFIX) and k not in env]:
        del os.environ[name]
    os.environ.update(env)
    limit_blas_threads()
    return _run_chunk(scenario, ego_item, opp_item, seed, trial_ids, initial, record, shield)


class RayRunner:
    """Runs parts of the trials (position arrays) as Ray tasks of one CPU each.

    ``backend``: what the rows record (``ray`` or ``ray:ADDRESS``); ``workers``: how many parts a
    cell is split into when no chunk size is given (the instance's CPUs)."""

    def __init__(self, workers, scenario, seed, trial_ids, initial, record, shield, *,
                 address: str | None = None):
        ray = require_ray()
        self._ray = ray
        self.backend = _connect(ray, address, workers)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = int(workers) if self.backend == "ray" else max(1, cpus)
        self._task = ray.remote(num_cpus=1, max_retries=0)(_run_task)
        self._scenario = ray.put(scenario)
        self._args = (seed, trial_ids, initial, record, shield)

    def parts(self, ego_item, opp_item, on_part):
        """``run`` of ``runlog.run_cell``: yields ``(positions, result)`` as each part ends."""
        ray = self._ray
        seed, trial_ids, initial, record, shield = self._args
        env = {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIX)}

        def run(parts):
            # a policy object is stored once for all the parts of the cell
            ego, opp = (item if isinstance(item, str) else ray.put(item)
                        for item in (ego_item, opp_item))
            pending = {self._task.remote(env, self._scenario, ego, opp, seed, trial_ids[pos],
                                         initial[pos], record, shield): pos for pos in parts}
            try:
                while pending:
                    (ref,), _ = ray.wait(list(pending), num_returns=1)
                    pos = pending.pop(ref)
                    result = ray.get(ref)
                    on_part(pos)
                    yield pos, result
            finally:
                for ref in pending:
                    ray.cancel(ref)
        return run

    def close(self):
        """Nothing to release: a local instance started here serves the process's later
        evaluations and ends with it (Ray's own exit handler)."""
