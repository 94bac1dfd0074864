"""Sweeps and the study as cluster jobs: submit, run, watch, gather.

  runs (a sweep's, or every part's of the study)
    -> jobs (`sweeps/jobs.py`: one per trained model, so none trains twice)
    -> submitit executor: a SLURM job array (or local processes in tests),
       each task `run_job`: its runs' train -> fine-tune -> evaluate -> row
    -> a gather job after all of them (SLURM dependency afterany): summary,
       report and figures from the rows (the study also publishes them)

Job state lives in files beside the rows (WORKDIR/jobs/<job>.json, written
by the launcher at submission and by the job as it runs) plus what `squeue`
says of the job ids still queued, so `--status` needs no accounting database
(a single-node SLURM has none). A rerun submits only the runs whose state is
not submitted, interrupted or failed; rows already made are skipped inside a
job as in a local sweep, and an interrupted training resumes from its
checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import shutil
import signal
import subprocess
import threading
import time
from typing import Callable, Optional, Sequence

import ml_collections

from avplan_jax import config_identity
from avplan_jax.evaluation import report
from avplan_jax.sweeps import cost
from avplan_jax.sweeps import jobs as jobs_lib
from avplan_jax.sweeps import parts as parts_lib
from avplan_jax.sweeps import plan
from avplan_jax.train import host_devices
from avplan_jax.train import interruption
from avplan_jax.workflows import study
from avplan_jax.workflows import sweep_runner as runner

LAUNCHERS = ("local", "slurm")
JOBS_FOLDER = "jobs"
# Signals that stop a job as "interrupted": SIGTERM is what scancel, the time
# limit and preemption send; SIGUSR2 is submitit's warning before the time
# limit (sbatch --signal), turned into SIGTERM so a training in flight saves.
_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


# ------------------------------------------------------------------- plans


def sweep_job_runs(
    sweep_config: ml_collections.ConfigDict,
    workdir: str,
    cells: Sequence[str] = (),
    seeds: Sequence[int] = (),
) -> list[jobs_lib.JobRun]:
  """The selected runs of one sweep, rows in `workdir`."""
  workdir = os.path.abspath(workdir)
  return [
      jobs_lib.JobRun(sweep_config, workdir, run)
      for run in runner.select_runs(plan.expand(sweep_config), cells, seeds)
  ]


def sweep_jobs(
    sweep_config, workdir: str, cells=(), seeds=()
) -> list[jobs_lib.Job]:
  """Jobs of a sweep: models in WORKDIR/runs, as a local sweep keeps them."""
  models = os.path.join(os.path.abspath(workdir), "runs")
  return jobs_lib.group_jobs(
      sweep_job_runs(sweep_config, workdir, cells, seeds), lambda _: models
  )


def study_models_dir(workdir: str) -> str:
  """One models folder for every part of a cluster study: influence and
  geometric runs reuse the grid's models instead of training them again."""
  return os.path.join(os.path.abspath(workdir), "models")


def study_jobs(
    parts: Sequence[parts_lib.Part],
    workdir: str,
    results_root: str,
    say: Callable[[str], None] = print,
) -> list[jobs_lib.Job]:
  """Jobs of the study's parts, after picking up published rows and
  borrowing identical ones (`study.pick_up_rows`, `borrow_identical_rows`),
  so a published run is done, as in a local sitting."""
  workdir = os.path.abspath(workdir)
  job_runs = []
  for part in parts:
    scratch = os.path.join(workdir, part.name)
    study.take_published_rows(part, scratch, results_root, say)
    for step in part.steps:
      job_runs += sweep_job_runs(step.sweep_config, scratch, step.cells)
  models = study_models_dir(workdir)
  return jobs_lib.group_jobs(job_runs, lambda _: models)


# ----------------------------------------------------------------- records


def jobs_dir(root: str) -> str:
  return os.path.join(os.path.abspath(root), JOBS_FOLDER)


def record_path(root: str, job: jobs_lib.Job) -> str:
  return os.path.join(jobs_dir(root), f"{job.name}.json")


def read_record(path: str) -> Optional[jobs_lib.JobRecord]:
  """The record at `path`; None if absent. A damaged one reads as failed."""
  if not os.path.exists(path):
    return None
  try:
    with open(path) as f:
      fields = json.load(f)
    return jobs_lib.JobRecord(**fields)
  except (OSError, ValueError, TypeError) as error:
    return jobs_lib.JobRecord(
        state=jobs_lib.FAILED, error=f"unreadable job record {path}: {error}"
    )


def write_record(path: str, record: jobs_lib.JobRecord) -> None:
  report.write_json(dataclasses.asdict(record), path)  # atomic


# -------------------------------------------------------------- the job


class JobInterrupted(BaseException):
  """A stop signal reached a job outside training (training saves first and
  raises `train.interruption.Interrupted`).

  A BaseException, as KeyboardInterrupt is: the handler raises it wherever
  the job happens to be, and library code that catches Exception to report
  a worker's error (the synthetic generator does) must not swallow it.
  """

  def __init__(self, signal_number: int):
    super().__init__(f"stopped by {signal.Signals(signal_number).name}")
    self.signal_number = signal_number


class _StopSignals:
  """The job's handler of stop signals, installed for its duration.

  Raising from a signal handler is how Ctrl-C works, but Python drops an
  exception raised while a garbage-collection callback runs (JAX has one)
  after printing it. So the handler also re-sends the signal to the process
  a second later, and again, until `disarm`: the stop is raised at the next
  place that can carry it. Inside training, the training's own handler
  takes these repeats as the one stop request it already has.
  """

  REPEAT_S = 1.0

  def __init__(self):
    self._armed = False
    self._timer: Optional[threading.Timer] = None

  def handle(self, signal_number, frame):
    del frame
    self._armed = True
    self._timer = threading.Timer(
        self.REPEAT_S, self._repeat, args=(signal_number,)
    )
    self._timer.daemon = True
    self._timer.start()
    raise JobInterrupted(signal_number)

  def _repeat(self, signal_number: int) -> None:
    if self._armed:
      os.kill(os.getpid(), signal_number)

  def disarm(self) -> None:
    self._armed = False
    if self._timer is not None:
      self._timer.cancel()


def _timeout_warning_handler(signal_number, frame):
  del signal_number, frame
  signal.raise_signal(signal.SIGTERM)


# Exceptions that mean "stopped by a signal", not "failed".
_INTERRUPTED = (JobInterrupted, KeyboardInterrupt, interruption.Interrupted)


def current_job_id() -> str:
  """The submitit / SLURM id of the job this process runs in ("" outside)."""
  try:
    import submitit  # pylint: disable=g-import-not-at-top

    return str(submitit.JobEnvironment().job_id)
  except (ImportError, RuntimeError, KeyError):
    return os.environ.get("SLURM_JOB_ID", "")


def run_job(job: jobs_lib.Job, record_file: str) -> list[str]:
  """Runs a job's runs in order (the function a cluster job executes).

  Writes the job's record as it goes: running, then done, interrupted (a
  stop signal; the exception is raised again so the scheduler sees the job
  end badly) or failed (with the error's first line). Returns the row paths.
  """
  job_id = current_job_id()
  previous = read_record(record_file)
  log = previous.log if previous else ""
  write_record(record_file, jobs_lib.JobRecord(jobs_lib.RUNNING, job_id, log))
  # submitit ignores SIGTERM (it waits for its own SIGUSR2); a job here stops
  # on it as a local command does on Ctrl-C.
  previous_handlers = {s: signal.getsignal(s) for s in _STOP_SIGNALS}
  stop_signals = _StopSignals()
  for stop in _STOP_SIGNALS:
    signal.signal(stop, stop_signals.handle)
  signal.signal(signal.SIGUSR2, _timeout_warning_handler)
  try:
    # A job's process is fresh: its runs' CPU devices are set before JAX
    # starts (the job asked SLURM for a core each: `cpus_per_task`).
    host_devices.request(job_host_devices(job))
    rows = []
    for job_run in job.runs:
      runner.execute(
          job_run.run,
          job_run.workdir,
          job_run.sweep_name,
          job.models_dir,
          runner.sweep_edition(job_run.sweep_config),
      )
      rows.append(
          os.path.join(job_run.workdir, "results", f"{job_run.run.name}.json")
      )
  except _INTERRUPTED:
    stop_signals.disarm()
    write_record(
        record_file, jobs_lib.JobRecord(jobs_lib.INTERRUPTED, job_id, log)
    )
    raise
  except Exception as error:  # pylint: disable=broad-except
    line = f"{type(error).__name__}: {str(error).splitlines()[0][:300]}"
    write_record(
        record_file, jobs_lib.JobRecord(jobs_lib.FAILED, job_id, log, line)
    )
    raise
  finally:
    stop_signals.disarm()
    for stop, handler in previous_handlers.items():
      signal.signal(stop, handler)
  write_record(record_file, jobs_lib.JobRecord(jobs_lib.DONE, job_id, log))
  return rows


# --------------------------------------------------------------- status


def squeue_states(job_ids: Sequence[str]) -> dict[str, str]:
  """{job id: squeue's state} of the ids SLURM still lists ({} if none):
  queued and running jobs, and for a few minutes (MinJobAge) ended ones
  with how they ended (`sweeps.jobs.ENDED`).

  Array tasks are listed as ARRAYID_TASK, as submitit names them.
  """
  ids = sorted({i for i in job_ids if i})
  if not ids:
    return {}
  try:
    listed = subprocess.run(
        ["squeue", "--noheader", "--array", "--states=all", "--format=%i %T"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
  except (OSError, subprocess.SubprocessError) as error:
    raise OSError(
        f"cannot ask SLURM for the job states (squeue): {error}"
    ) from None
  states = {}
  for line in listed.splitlines():
    parts = line.split()
    if len(parts) == 2 and parts[0] in ids:
      states[parts[0]] = parts[1]
  return states


@dataclasses.dataclass(frozen=True)
class RunStatus:
  job: jobs_lib.Job
  job_run: jobs_lib.JobRun
  state: str
  record: Optional[jobs_lib.JobRecord]
  note: str = ""  # of an `OTHER_CONFIG` run: how its row's config differs


def other_config_note(found: list) -> str:
  """The line under a run whose row another config made: the fields that
  differ (`sweep_runner.row_differences`) and what to do."""
  return (
      "row of another config ("
      + config_identity.describe_differences(found, "row", "asked", 3)
      + "): give --status the sweep's --config overrides, or rerun to "
      "remake it"
  )


def statuses(
    jobs: Sequence[jobs_lib.Job],
    root: str,
    queue: Callable[[Sequence[str]], dict] = squeue_states,
) -> list[RunStatus]:
  """The state of every run of `jobs` (`sweeps.jobs.run_state`)."""
  records = {job.name: read_record(record_path(root, job)) for job in jobs}
  live = [
      r.job_id
      for r in records.values()
      if r is not None and r.state in (jobs_lib.SUBMITTED, jobs_lib.RUNNING)
  ]
  queued = queue(live) if live else {}
  found = []
  for job in jobs:
    record = records[job.name]
    queue_state = queued.get(record.job_id) if record else None
    record = _settle(record_path(root, job), record, queue_state)
    for job_run in job.runs:
      has_row = runner.finished_row(job_run.workdir, job_run.run) is not None
      other = (
          None
          if has_row
          else runner.other_config_row(job_run.workdir, job_run.run)
      )
      state = jobs_lib.run_state(
          has_row, record, queue_state, other is not None
      )
      note = other_config_note(other) if other else ""
      found.append(RunStatus(job, job_run, state, record, note))
  return found


def _settle(path: str, record, queue_state: Optional[str]):
  """The record, updated in its file with how the scheduler says its job
  ended when the job could not say so itself (killed mid-compile, lost
  node), so that it outlives the scheduler's memory of the job."""
  if (
      record is None
      or record.state not in (jobs_lib.SUBMITTED, jobs_lib.RUNNING)
      or queue_state is None
  ):
    return record
  word = queue_state.upper()
  if word in jobs_lib.STOPPED_BY_SCHEDULER:
    state = jobs_lib.INTERRUPTED
  elif word in jobs_lib.ENDED_BADLY:
    state = jobs_lib.FAILED
  else:
    return record
  settled = dataclasses.replace(
      record, state=state, error=record.error or f"SLURM: {word}"
  )
  write_record(path, settled)
  return settled


def status_table(found: Sequence[RunStatus]) -> str:
  """One line per run and a count per state."""
  lines = [
      jobs_lib.status_line(s.job_run, s.state, s.record, note=s.note)
      for s in found
  ]
  counts = {}
  for s in found:
    counts[s.state] = counts.get(s.state, 0) + 1
  lines.append(
      ", ".join(f"{counts[s]} {s}" for s in jobs_lib.STATES if s in counts)
  )
  return "\n".join(lines)


def jobs_to_submit(found: Sequence[RunStatus]) -> list[jobs_lib.Job]:
  """Jobs with a run that is not submitted, interrupted or failed, and no
  run still pending or running (a job in the queue is left to finish)."""
  by_job: dict[str, list[RunStatus]] = {}
  for s in found:
    by_job.setdefault(s.job.name, []).append(s)
  chosen = []
  for members in by_job.values():
    states = {s.state for s in members}
    if states & {jobs_lib.PENDING, jobs_lib.RUNNING}:
      continue
    if states & set(jobs_lib.RESUBMIT):
      chosen.append(members[0].job)
  return chosen


# ------------------------------------------------------------- estimates


def job_estimate(job: jobs_lib.Job) -> cost.Estimate:
  """Estimated seconds of a job from its counted work (`sweeps.cost`)."""
  work = cost.count_work(r.run for r in job.runs)
  return cost.estimate(work, job.runs[0].run.config)


def equivalent_command(
    job: jobs_lib.Job, config_flags: Sequence[str] = ()
) -> str:
  """The local command line(s) that make the same rows as `job` (one
  `experiments.sweep` call per sweep of the job), each sweep named by its
  `sweep.remake` (`configs/sweeps/__init__.make_sweep`): a sweep built on
  another base than its file's preset, as the second edition's are, names
  what builds it, so the command makes the job's runs, hash for hash."""
  commands = []
  by_sweep: dict[tuple[str, str], list[jobs_lib.JobRun]] = {}
  for job_run in job.runs:
    remake = job_run.sweep_config.sweep.remake
    by_sweep.setdefault((remake, job_run.workdir), []).append(job_run)
  for (remake, workdir), members in by_sweep.items():
    words = [
        "python",
        "-m",
        "experiments.sweep",
        f"--config={remake}",
        f"--workdir={workdir}",
        f"--models_dir={job.models_dir}",
        *config_flags,
    ]
    for cell in dict.fromkeys(m.run.cell for m in members):
      words.append(f"--cell={cell}")
    for seed in dict.fromkeys(m.run.seed for m in members):
      words.append(f"--seed={seed}")
    words.append("--report=false")
    commands.append(shlex.join(words))
  return " && ".join(commands)


def describe_jobs(
    jobs: Sequence[jobs_lib.Job], config_flags: Sequence[str] = ()
) -> str:
  """The dry run: per job its runs, estimated time and equivalent command."""
  lines = []
  total = 0.0
  for job in jobs:
    estimate = job_estimate(job)
    total += estimate.seconds
    lines.append(
        f"job {job.name}: {len(job.runs)} runs, about "
        f"{cost.describe_seconds(estimate.seconds)} ({estimate.basis})"
    )
    lines += [f"    {r.label}" for r in job.runs]
    lines.append(f"    same as: {equivalent_command(job, config_flags)}")
  lines.append(
      f"{len(jobs)} jobs, about {cost.describe_seconds(total)} of job time"
  )
  return "\n".join(lines)


def timeout_minutes(
    jobs: Sequence[jobs_lib.Job], cluster: ml_collections.ConfigDict
) -> int:
  """The jobs' time limit: the configured one, else 3x the longest job's
  estimate, at least 30 minutes."""
  if cluster.timeout_min > 0:
    return int(cluster.timeout_min)
  longest = max((job_estimate(j).seconds for j in jobs), default=0.0)
  return max(30, int(3 * longest / 60) + 1)


# ------------------------------------------------------------ submission


def job_host_devices(job: jobs_lib.Job) -> int:
  """The `train.host_devices` of a job's runs (one process, so one count)."""
  return host_devices.shared_count(
      job_run.run.config.train.host_devices for job_run in job.runs
  )


def cpus_per_task(
    cluster: ml_collections.ConfigDict, jobs: Sequence[jobs_lib.Job]
) -> int:
  """The cores each job asks for: `cluster.cpus_per_task`, or at 0 one per
  host device its runs train on (the most of any job: one array, one
  request).

  Raises:
    ValueError: a CPU job (no GPUs) would get fewer cores than host devices,
      which would then share cores and train slower than on fewer devices.
  """
  needed = max((job_host_devices(job) for job in jobs), default=1)
  if not cluster.cpus_per_task:
    return needed
  if not cluster.gpus_per_node and cluster.cpus_per_task < needed:
    raise ValueError(
        f"--cluster.cpus_per_task={cluster.cpus_per_task} is fewer cores than "
        f"the runs' train.host_devices={needed} (one core each); leave "
        "cpus_per_task at 0 to follow it, or lower train.host_devices"
    )
  return int(cluster.cpus_per_task)


def describe_resources(
    cluster: ml_collections.ConfigDict, minutes: int, cpus: int
) -> str:
  """What each job asks SLURM for, in sbatch's words (`cpus`: the
  `cpus_per_task` of the jobs)."""
  words = [
      f"--partition={cluster.partition or '(default)'}",
      f"--time={minutes}",
      f"--cpus-per-task={cpus}",
      f"--mem={cluster.mem_gb:g}G",
  ]
  if cluster.gpus_per_node:
    words.append(f"--gpus-per-node={cluster.gpus_per_node}")
  words += [
      f"--{k}={v}" for k, v in sbatch_options(cluster.sbatch_options).items()
  ]
  return "each job: sbatch " + " ".join(words)


def sbatch_options(text: str) -> dict[str, str]:
  """'account=lab qos=low' -> {"account": "lab", "qos": "low"}."""
  options = {}
  for word in shlex.split(text):
    key, sep, value = word.partition("=")
    if not sep or not key:
      raise ValueError(
          f"--cluster.sbatch_options: {word!r} is not key=value "
          f"(e.g. 'account=lab qos=low')"
      )
    options[key.lstrip("-")] = value
  return options


def make_executor(
    root: str,
    cluster: ml_collections.ConfigDict,
    timeout_min: int,
    cpus: int,
    backend: str = "slurm",
):
  """A submitit executor for `backend` ("slurm", or "local" for tests) whose
  jobs ask for `cpus` cores each (`cpus_per_task`).

  Raises:
    OSError: submitit is not installed, or SLURM's sbatch is not on PATH.
  """
  try:
    import submitit  # pylint: disable=g-import-not-at-top
  except ImportError:
    raise OSError(
        "--launcher=slurm needs submitit: pip install -e '.[cluster]'"
    ) from None
  if backend == "slurm" and shutil.which("sbatch") is None:
    raise OSError(
        "--launcher=slurm: SLURM's sbatch is not on PATH here; submit from a "
        "login node of the cluster"
    )

  folder = cluster.log_folder or os.path.join(jobs_dir(root), "logs")
  executor = submitit.AutoExecutor(folder=folder, cluster=backend)
  parameters = dict(
      timeout_min=timeout_min,
      cpus_per_task=int(cpus),
      tasks_per_node=1,
      nodes=1,
      name="avplan",
  )
  if backend == "slurm":
    parameters.update(
        slurm_array_parallelism=int(cluster.array_parallelism),
        slurm_additional_parameters=sbatch_options(cluster.sbatch_options),
    )
    if cluster.partition:
      parameters["slurm_partition"] = cluster.partition
    if cluster.gpus_per_node:
      parameters["gpus_per_node"] = int(cluster.gpus_per_node)
    if cluster.mem_gb:
      parameters["mem_gb"] = float(cluster.mem_gb)
  executor.update_parameters(**parameters)
  return executor


def sbatch_refusal(error: Exception) -> OSError:
  """sbatch's refusal (submitit's FailedJobError, whose traceback runs to
  ~40 lines) as one OSError in sbatch's words, e.g. "sbatch refused the
  jobs: invalid partition specified: cpu; ...": the commands print it as one
  line."""
  said = [
      line.strip().removeprefix("sbatch: error: ")
      for line in str(error).splitlines()
      if line.strip()
  ]
  return OSError("sbatch refused the jobs: " + "; ".join(said))


def submitted_or_refused(submit_jobs: Callable[[], object]):
  """`submit_jobs()`, with sbatch's refusal raised as `sbatch_refusal`."""
  import submitit  # pylint: disable=g-import-not-at-top

  try:
    return submit_jobs()
  except submitit.core.utils.FailedJobError as e:
    raise sbatch_refusal(e) from e


def submit(jobs: Sequence[jobs_lib.Job], root: str, executor) -> list:
  """Submits `jobs` as one array (SLURM) and writes their records; returns
  the submitit jobs.

  Raises:
    OSError: sbatch refused them (`sbatch_refusal`: e.g. no such partition).
  """
  if not jobs:
    return []
  os.makedirs(jobs_dir(root), exist_ok=True)

  def submit_array():
    with executor.batch():
      return [
          executor.submit(run_job, job, record_path(root, job)) for job in jobs
      ]

  submitted = submitted_or_refused(submit_array)
  for job, handle in zip(jobs, submitted):
    path = record_path(root, job)
    record = read_record(path)
    # A fast job may already have said it is running; keep its word.
    if record is None or record.job_id != str(handle.job_id):
      write_record(
          path,
          jobs_lib.JobRecord(
              jobs_lib.SUBMITTED, str(handle.job_id), str(handle.paths.stdout)
          ),
      )
  return submitted


def submit_after(executor, after: Sequence, function, *args):
  """Submits `function(*args)` to start once every job of `after` has ended
  (SLURM afterany), e.g. the gather step. SLURM only."""
  ids = sorted({str(j.job_id).split("_")[0] for j in after})
  extra = dict(executor.parameters.get("slurm_additional_parameters") or {})
  extra["dependency"] = "afterany:" + ":".join(ids)
  executor.update_parameters(slurm_additional_parameters=extra, name="gather")
  return submitted_or_refused(lambda: executor.submit(function, *args))


def wait(submitted: Sequence, poll_s: float = 2.0) -> None:
  """Blocks until every submitted job has ended (their errors are in the
  records and logs, not raised here)."""
  while not all(job.done() for job in submitted):
    time.sleep(poll_s)


def gather_sweep(
    sweep_config,
    workdir: str,
    write_report: bool = True,
    jobs: Sequence[jobs_lib.Job] = (),
    say: Callable[[str], None] = print,
) -> list[dict]:
  """The sweep's summary and report from its rows (the gather job), made
  only once every run of `jobs` has its row: a gather after a failed or
  interrupted job says what is missing and leaves the report to the rerun's
  gather (or to --rewrite_reports). Returns the summary ([] if not made)."""
  missing = [
      job_run.label
      for job in jobs
      for job_run in job.runs
      if runner.finished_row(job_run.workdir, job_run.run) is None
  ]
  if missing:
    say(
        f"not gathered: {len(missing)} runs lack rows ({', '.join(missing[:3])}"
        + (", ..." if len(missing) > 3 else "")
        + "); rerun the launcher, or --rewrite_reports for what is there"
    )
    return []
  return runner.gather(sweep_config, workdir, write_report)


def gather_study(
    parts: Sequence[parts_lib.Part],
    workdir: str,
    results_root: str,
    repository: str,
    findings_page: Optional[Callable[[str], Optional[str]]] = None,
) -> list[str]:
  """Publishes the study's finished parts (the gather job), then its
  findings page (`findings_page`: the plan's own, as in `study.gather`)."""
  return study.gather(
      parts,
      workdir,
      results_root,
      repository=repository,
      findings_page=findings_page,
  )


# ---------------------------------------------------------------- launching


def no_queue(job_ids: Sequence[str]) -> dict[str, str]:
  """The queue of the local backend: it keeps none to ask, so a job in
  flight reads as its record says until it ends."""
  del job_ids
  return {}


@dataclasses.dataclass(frozen=True)
class Launch:
  """What `launch` submitted: the jobs, their submitit handles, the gather."""

  jobs: tuple[jobs_lib.Job, ...]
  submitted: tuple
  gather: object = None


def launch(
    jobs: Sequence[jobs_lib.Job],
    root: str,
    cluster: ml_collections.ConfigDict,
    gather: Callable,
    gather_args: tuple,
    *,
    backend: str = "slurm",
    dry_run: bool = False,
    config_flags: Sequence[str] = (),
    say: Callable[[str], None] = print,
) -> Launch:
  """Submits the jobs that still have work (`jobs_to_submit`) and a gather
  job after them; with dry_run, describes them and submits nothing.

  With the local backend (tests) nothing waits on dependencies: the caller
  waits for `Launch.submitted` and calls `gather` itself.
  """
  queue = squeue_states if backend == "slurm" else no_queue
  todo = jobs_to_submit(statuses(jobs, root, queue))
  done = len(jobs) - len(todo)
  if dry_run:
    say(describe_jobs(todo, config_flags))
    say(
        describe_resources(
            cluster,
            timeout_minutes(todo, cluster),
            cpus_per_task(cluster, todo),
        )
    )
    say(f"({done} of {len(jobs)} jobs need nothing: done, queued or running)")
    return Launch(tuple(todo), ())
  if not todo:
    say(f"nothing to submit: the {len(jobs)} jobs are done, queued or running")
    return Launch((), ())
  executor = make_executor(
      root,
      cluster,
      timeout_minutes(todo, cluster),
      cpus_per_task(cluster, todo),
      backend,
  )
  submitted = submit(todo, root, executor)
  gather_job = None
  if backend == "slurm":
    gather_job = submit_after(executor, submitted, gather, *gather_args)
  ids = sorted({str(j.job_id).split("_")[0] for j in submitted})
  say(
      f"submitted {len(todo)} jobs (SLURM {' '.join(ids)})"
      + (f", gather job {gather_job.job_id} after them" if gather_job else "")
      + f"; logs in {executor.folder}"
  )
  return Launch(tuple(todo), tuple(submitted), gather_job)
