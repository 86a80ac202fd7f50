"""The paper's Table I experiment on Ray: one task per trial (``endotwin.sweep``).

Each Ray task builds one twin and runs one planned trial through the Rust library
(``endotwin::experiment::run_planned_trial``) in a scratch folder on its worker, and returns
the trial's files; the driver writes them into ``out/trials/<label>/`` (``result.toml``
last, which marks the trial finished) as they arrive, then gathers all trials into the
outputs of ``endotwin experiment`` (``table.md``, ``results.csv``, ``results.json``,
``fig7.png``) with the same Rust code. The workers need no shared file system.

* A worker that dies loses only its trial: Ray retries it (``max_retries``).
* A sweep given an output folder that already holds finished trials runs only the others
  (a driver that died keeps every trial it had written).
* The same seeds give the same outputs as a local run, byte for byte, apart from the
  wall-clock fields (``wall_time_s``, ``real_time_factor``, the table's wall-time line and
  the job count).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Optional, Sequence

from . import _endotwin


def _options(tasks, trials, methods, seed, depth, goal_advance_m, time_limit_s, scenario_dir,
             anatomies=0, anatomy_tissue=None, scenario_files=()):
    if isinstance(scenario_files, (str, os.PathLike)):
        scenario_files = [scenario_files]
    return dict(
        tasks=[int(t) for t in tasks],
        trials=int(trials),
        methods=[str(m) for m in methods],
        seed=int(seed),
        depth=depth,
        goal_advance_m=goal_advance_m,
        time_limit_s=time_limit_s,
        scenario_dir=None if scenario_dir is None else str(scenario_dir),
        anatomies=int(anatomies),
        anatomy_tissue=anatomy_tissue,
        # Absolute: a worker resolves them itself (so each must see them at the same path).
        scenario_files=[os.path.abspath(str(f)) for f in scenario_files],
    )


def _trial_task(opts: dict, index: int, crash_marker: Optional[str] = None):
    """Runs planned trial ``index`` on this worker; returns (label, {file name: bytes})."""
    if crash_marker is not None and not os.path.exists(crash_marker):
        # Test hook: this worker process dies (no exception, no cleanup) on the first try.
        Path(crash_marker).write_text("crashed once\n")
        os._exit(1)
    scratch = tempfile.mkdtemp(prefix="endotwin-trial-")
    try:
        label, _success = _endotwin.run_trial(scratch, index=index, **opts)
        folder = Path(scratch) / "trials" / label
        files = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
        return label, files
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _store(out: Path, label: str, files: dict) -> None:
    folder = out / "trials" / label
    folder.mkdir(parents=True, exist_ok=True)
    marker = _endotwin.trial_result_file()
    # The marker goes last, through a rename: a half-written trial is not "finished".
    for name in sorted(files, key=lambda n: n == marker):
        part = folder / (name + ".part")
        part.write_bytes(files[name])
        os.replace(part, folder / name)


def sweep(
    out,
    tasks: Sequence[int] = (1, 2, 3),
    trials: int = 8,
    methods: Sequence[str] = ("planning", "no-planning"),
    seed: int = 1,
    depth: Optional[str] = None,
    goal_advance_m: Optional[float] = None,
    time_limit_s: Optional[float] = None,
    scenario_dir=None,
    anatomies: int = 0,
    anatomy_tissue: Optional[str] = None,
    scenario_files: Sequence = (),
    address: Optional[str] = None,
    max_retries: int = 3,
    _crash_marker: Optional[str] = None,
) -> dict:
    """Runs the experiment (``endotwin experiment`` with the same options) as Ray tasks.

    ``anatomies``: randomised colons of the benchmark (``--anatomies``; generated from ``seed``
    on each worker, no files), ``anatomy_tissue``: their wall (``"rigid"`` or
    ``"compliant"``, ``--anatomy-tissue``), ``scenario_files``: scenario files run as cases of
    their own (``--scenario-file``; every worker must see them at the same absolute path).
    ``address``: a Ray cluster to join (``"auto"`` for the one ``ray start`` made on this
    machine, or ``"HOST:6379"``); without one, the Ray already initialised in this process
    is used, or a local one is started. Returns ``{"ran": [...], "skipped": [...],
    "results_csv": str, "out": str}``.
    """
    import ray  # optional dependency: pip install 'endotwin[ray]'

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opts = _options(tasks, trials, methods, seed, depth, goal_advance_m, time_limit_s, scenario_dir,
                    anatomies, anatomy_tissue, scenario_files)
    labels = _endotwin.plan_trials(str(out), **opts)
    marker = _endotwin.trial_result_file()
    todo = [i for i, label in enumerate(labels) if not (out / "trials" / label / marker).is_file()]
    skipped = [labels[i] for i in range(len(labels)) if i not in set(todo)]
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, logging_level="warning")
    task = ray.remote(num_cpus=1, max_retries=int(max_retries))(_trial_task)
    t0 = time.monotonic()
    pending = {task.remote(opts, i, _crash_marker): i for i in todo}
    ran = []
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            pending.pop(ref)
            label, files = ray.get(ref)
            _store(out, label, files)
            ran.append(label)
    wall = time.monotonic() - t0
    cpus = int(ray.cluster_resources().get("CPU", 1))
    jobs = max(1, min(cpus, len(todo) or 1))
    csv = _endotwin.gather(str(out), wall_time_s=wall, jobs=jobs, **opts)
    return {"ran": ran, "skipped": skipped, "results_csv": csv, "out": str(out), "wall_time_s": wall}


def run_local(out, tasks=(1, 2, 3), trials=8, methods=("planning", "no-planning"), seed=1, depth=None,
              goal_advance_m=None, time_limit_s=None, scenario_dir=None, jobs=1, anatomies=0,
              anatomy_tissue=None, scenario_files=()) -> None:
    """The same experiment without Ray, in this process (``endotwin experiment``)."""
    opts = _options(tasks, trials, methods, seed, depth, goal_advance_m, time_limit_s, scenario_dir,
                    anatomies, anatomy_tissue, scenario_files)
    _endotwin.run_local(str(out), jobs=int(jobs), **opts)
