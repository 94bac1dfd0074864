"""Cluster jobs: the runs of a sweep or of the study grouped so that no model
is trained twice, and what each job's record says about it.

A *job* is what a launcher submits: every run that shares one trained model
(same models folder, same training key: a grid cell, its fine-tuned twin, an
influence run re-evaluating it) goes into one job, in plan order, so the first
run trains the model and the others reuse it; no job waits for another's model.

A job's *record* (`JobRecord`, WORKDIR/jobs/<job>.json) is written by the
launcher when it submits the job and by the job as it runs: submitted ->
running -> done | interrupted (SIGINT / SIGTERM: `scancel`, the time limit,
preemption; the rerun resumes from the checkpoint) | failed (any other
error). Each writer keeps the job id it knows, so a record left by an earlier
attempt is not mistaken for the current one.

Plain data and pure functions; `workflows/cluster.py` submits and runs jobs.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Optional, Sequence

import ml_collections

from avplan_jax.sweeps import plan

# What a run can be, as `--status` lists it.
DONE = "done"
# Its row exists but was made by another config: most often the same sweep
# submitted with --config overrides this command was not given.
OTHER_CONFIG = "other config"
PENDING = "pending"  # submitted, waiting in the queue
RUNNING = "running"
INTERRUPTED = "interrupted"
FAILED = "failed"
NOT_SUBMITTED = "not submitted"
STATES = (
    DONE,
    OTHER_CONFIG,
    PENDING,
    RUNNING,
    INTERRUPTED,
    FAILED,
    NOT_SUBMITTED,
)
# States a rerun submits again (a row of another config is remade, as a
# local run remakes it).
RESUBMIT = (OTHER_CONFIG, INTERRUPTED, FAILED, NOT_SUBMITTED)

# SLURM's words for jobs that have ended, which squeue keeps listing for a
# few minutes (MinJobAge). A job the scheduler stopped (scancel, its time
# limit, preemption) is interrupted even when it was killed before it could
# say so itself, e.g. inside a long XLA compile, where Python runs no signal
# handler until the compile returns.
STOPPED_BY_SCHEDULER = ("CANCELLED", "TIMEOUT", "PREEMPTED", "DEADLINE")
ENDED_BADLY = ("FAILED", "OUT_OF_MEMORY", "NODE_FAIL", "BOOT_FAIL")
ENDED = STOPPED_BY_SCHEDULER + ENDED_BADLY + ("COMPLETED",)

# What job records can say (`JobRecord.state`).
SUBMITTED = "submitted"
RECORD_STATES = (SUBMITTED, RUNNING, DONE, INTERRUPTED, FAILED)


@dataclasses.dataclass(frozen=True)
class JobRun:
  """One run of a job: the sweep it belongs to and where its row goes."""

  sweep_config: ml_collections.ConfigDict  # locked, with its `sweep` section
  workdir: str  # the sweep workdir that holds its row
  run: plan.Run

  @property
  def sweep_name(self) -> str:
    return self.sweep_config.sweep.name

  @property
  def label(self) -> str:
    return f"{self.sweep_name}/{self.run.name}"


@dataclasses.dataclass(frozen=True)
class Job:
  """Runs that share one trained model, run in order by one cluster job."""

  name: str
  models_dir: str
  runs: tuple[JobRun, ...]


def _job_name(first: JobRun) -> str:
  """'quality_grid.range_20m_fov_70__seed0': file- and sbatch-safe."""
  return re.sub(r"[^A-Za-z0-9_.+-]", "_", first.label.replace("/", "."))


def group_jobs(job_runs: Sequence[JobRun], models_dir_of) -> list[Job]:
  """Groups runs by (models folder, training key), in first-appearance order.

  Args:
    job_runs: the runs, in plan order.
    models_dir_of: JobRun -> the folder its trained model lives in.

  Returns:
    One job per trained model; a job's name is its first run's label (a
    suffix keeps names unique).
  """
  groups: dict[tuple[str, str], list[JobRun]] = {}
  models: dict[tuple[str, str], str] = {}
  for job_run in job_runs:
    folder = models_dir_of(job_run)
    key = (folder, plan.training_key(job_run.run.config))
    groups.setdefault(key, []).append(job_run)
    models[key] = folder
  jobs, names = [], set()
  for key, members in groups.items():
    name = _job_name(members[0])
    while name in names:
      name += "+"
    names.add(name)
    jobs.append(Job(name=name, models_dir=models[key], runs=tuple(members)))
  return jobs


@dataclasses.dataclass(frozen=True)
class JobRecord:
  """What a job's record file says (see the module docstring)."""

  state: str
  job_id: str = ""
  log: str = ""
  error: str = ""  # the one line of a failed job

  def __post_init__(self):
    if self.state not in RECORD_STATES:
      raise ValueError(
          f"job record state {self.state!r}: expected one of {RECORD_STATES}"
      )


def run_state(
    has_row: bool,
    record: Optional[JobRecord],
    queue_state: Optional[str],
    other_row: bool = False,
) -> str:
  """The `--status` state of one run (one of `STATES`).

  Args:
    has_row: the run's row, made by exactly its config, exists.
    record: its job's record, None if the job was never submitted.
    queue_state: the scheduler's word for the record's job id ("PENDING",
      "RUNNING", ... as squeue says), None when the scheduler no longer
      lists it.
    other_row: where the run's row should be lies a row made by another
      config. Its run is `OTHER_CONFIG` when no job of it is known or its
      last job ended well: that job made the row, under settings this
      status was not given (a job that ended otherwise keeps its state).
  """
  if has_row:
    return DONE
  if record is None:
    return OTHER_CONFIG if other_row else NOT_SUBMITTED
  if record.state in (INTERRUPTED, FAILED):
    return record.state
  if queue_state is not None:
    word = queue_state.upper()
    if word in STOPPED_BY_SCHEDULER:
      return INTERRUPTED
    if word in ENDED_BADLY:
      return FAILED
    if word not in ENDED:
      return PENDING if word == "PENDING" else RUNNING
  if record.state == DONE and other_row:
    return OTHER_CONFIG
  # Gone from the queue without a row: killed without a word (SIGKILL, a
  # lost node), or done without leaving one.
  return FAILED


def status_line(
    job_run: JobRun, state: str, record, width: int = 48, note: str = ""
) -> str:
  """'quality_grid/range_20m_fov_70__seed0   running   123_4   LOG', and
  under it a failed job's error or, for `OTHER_CONFIG`, `note` (the fields
  in which the row's config differs)."""
  job_id = record.job_id if record else "-"
  log = record.log if record and record.log else "-"
  line = f"{job_run.label:{width}s} {state:13s} {job_id:>10s}  {log}"
  if record and record.error and state == FAILED:
    line += f"\n{'':{width}s}   {record.error}"
  if note and state == OTHER_CONFIG:
    line += f"\n{'':{width}s}   {note}"
  return line
