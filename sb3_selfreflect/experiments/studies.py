"""
The storage of an Optuna study shared by workers that may die: a killed worker's trial is failed
once its heartbeat is stale and run again by another worker, and a database restart costs a
heartbeat, not the trial.
"""

import warnings
from dataclasses import dataclass
from datetime import datetime

import optuna
import sqlalchemy.engine
import sqlalchemy.exc
import sqlalchemy.orm
from optuna.storages._rdb import models
from optuna.storages._rdb.storage import _create_scoped_session


@dataclass(frozen=True)
class StudyOptions:
    """
    :param heartbeat_interval: seconds between a running trial's heartbeats
    :param grace_period: seconds without a heartbeat after which a running trial is stale: the next
        worker to start a trial fails it and queues it again
    :param max_retry: times a stale trial is queued again (its copies included)
    """

    heartbeat_interval: int = 60
    grace_period: int = 120
    max_retry: int = 3

    def __post_init__(self) -> None:
        for name in ("heartbeat_interval", "grace_period"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be at least 1 second")
        if self.grace_period <= self.heartbeat_interval:
            raise ValueError(
                f"grace_period={self.grace_period} must be longer than heartbeat_interval={self.heartbeat_interval}: "
                "a live trial would be taken for a dead one"
            )
        if self.max_retry < 0:
            raise ValueError(f"max_retry={self.max_retry!r} must be >= 0")


class ResilientRDBStorage(optuna.storages.RDBStorage):
    """
    Optuna's RDBStorage whose heartbeat outlives a database restart. Optuna's heartbeat thread ends
    at the first error, so a restart during a trial would leave a live trial without heartbeats, to
    be failed and run twice; here a beat that cannot reach the server is skipped with a warning and
    the next one reconnects (``pool_pre_ping`` replaces the connections the restart closed).
    """

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        """
        Optuna's stale trials, and those whose worker died before their first heartbeat: Optuna skips
        a running trial without one, which then stays running for ever, counted by every worker's
        ``--max-total-trials``. Such a trial is stale once it started more than the grace period ago.
        """
        stale = super()._get_stale_trial_ids(study_id)
        assert self.grace_period is not None  # study_storage always sets it
        now = datetime.now()  # the clock Optuna writes a trial's start with, as the workers' local time
        with _create_scoped_session(self.scoped_session) as session:
            silent = (
                session.query(models.TrialModel)
                .options(sqlalchemy.orm.selectinload(models.TrialModel.heartbeats))
                .filter(models.TrialModel.state == optuna.trial.TrialState.RUNNING)
                .filter(models.TrialModel.study_id == study_id)
                .all()
            )
            for trial in silent:
                started = trial.datetime_start
                if not trial.heartbeats and started is not None and (now - started).total_seconds() > self.grace_period:
                    stale.append(trial.trial_id)
        return stale

    def record_heartbeat(self, trial_id: int) -> None:
        try:
            super().record_heartbeat(trial_id)
        except (sqlalchemy.exc.OperationalError, optuna.exceptions.StorageInternalError) as error:
            warnings.warn(
                f"heartbeat of trial {trial_id} skipped, the study's database is unreachable: {describe(error)}",
                stacklevel=2,
            )


def is_database_url(storage: str) -> bool:
    """Whether ``storage`` names a database (SQLAlchemy URL), not rl-zoo3's journal file (``*.log``)."""
    return not storage.endswith(".log")


def study_storage(url: str, options: StudyOptions | None = None) -> optuna.storages.RDBStorage:
    """
    :param url: a SQLAlchemy URL (``sqlite:///study.db``, ``postgresql+psycopg2://user@host/db``)
    :param options: heartbeat and retries (default :class:`StudyOptions`)
    :return: the study's storage with heartbeats, stale trials queued again (Optuna's
        ``RetryHeartbeatStaleTrialCallback``, which marks each copy with the trial it retries)
    """
    options = options or StudyOptions()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return ResilientRDBStorage(
            url,
            engine_kwargs=dict(pool_pre_ping=True),
            heartbeat_interval=options.heartbeat_interval,
            grace_period=options.grace_period,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                max_retry=options.max_retry
            ),
        )


def fail_stale_trials(study: optuna.Study) -> None:
    """Fail (and queue again) the study's trials whose worker stopped beating, now rather than at the next trial."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def database_error(error: BaseException) -> BaseException | None:
    """
    The database error behind ``error``, if any: in its chain of causes and contexts, since Optuna
    may fail again while handling it (5.1's ``_run_trial`` then raises ``UnboundLocalError``).
    """
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        if isinstance(current, (sqlalchemy.exc.SQLAlchemyError, optuna.exceptions.StorageInternalError)):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def describe(error: BaseException) -> str:
    """The first line of what the database driver said (Optuna wraps some errors in a message of its own)."""
    cause = error.__cause__ or error
    text = str(cause).strip()
    return f"{type(cause).__name__}: {text.splitlines()[0]}" if text else type(cause).__name__


def redacted(url: str) -> str:
    """``url`` with its password hidden, for messages."""
    try:
        return sqlalchemy.engine.make_url(url).render_as_string(hide_password=True)
    except sqlalchemy.exc.ArgumentError:
        return url
