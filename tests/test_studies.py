"""The storage of a shared Optuna study: heartbeats, stale trials run again, database errors named."""

import time

import optuna
import pytest
import sqlalchemy.exc

from sb3_selfreflect.experiments.studies import (
    ResilientRDBStorage,
    StudyOptions,
    database_error,
    describe,
    fail_stale_trials,
    is_database_url,
    redacted,
    study_storage,
)


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used with Study.optimize")
def test_a_trial_whose_heartbeat_stops_is_failed_and_queued_again(tmp_path) -> None:
    storage = study_storage(f"sqlite:///{tmp_path / 'study.db'}", StudyOptions(heartbeat_interval=1, grace_period=2))
    study = optuna.create_study(storage=storage, study_name="s")
    dead = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
    storage.record_heartbeat(dead._trial_id)  # one beat, then its worker is gone
    alive = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
    fail_stale_trials(study)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.RUNNING] * 2  # not yet stale
    # SQLite's clock (CURRENT_TIMESTAMP, which Optuna's heartbeats use) counts whole seconds: beyond
    # the 2 s grace period by more than one of them, whatever the fractions.
    time.sleep(3.5)
    storage.record_heartbeat(alive._trial_id)
    fail_stale_trials(study)
    dead_now, alive_now, copy = study.trials
    assert dead_now.state == optuna.trial.TrialState.FAIL and alive_now.state == optuna.trial.TrialState.RUNNING
    assert copy.state == optuna.trial.TrialState.WAITING and copy.system_attrs["failed_trial"] == dead.number
    assert copy.params == dead_now.params
    # The next ask takes the copy, with the dead trial's parameters.
    assert study.ask().params == dead_now.params


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used with Study.optimize")
def test_a_trial_whose_worker_died_before_its_first_heartbeat_is_failed_too(tmp_path) -> None:
    # Optuna skips a running trial with no heartbeat at all: it stayed running for ever, counted by
    # every worker's --max-total-trials (seen when a database stopped right after a trial began).
    storage = study_storage(f"sqlite:///{tmp_path / 'study.db'}", StudyOptions(heartbeat_interval=1, grace_period=2))
    study = optuna.create_study(storage=storage, study_name="s")
    silent = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})  # no beat ever
    fail_stale_trials(study)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.RUNNING]  # it may still be starting
    time.sleep(2.5)
    fresh = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})  # started within the grace period
    fail_stale_trials(study)
    states = {t.number: t.state for t in study.trials}
    assert (
        states[silent.number] == optuna.trial.TrialState.FAIL
        and states[fresh.number] == optuna.trial.TrialState.RUNNING
    )
    copy = next(t for t in study.trials if t.system_attrs.get("failed_trial") == silent.number)
    assert copy.state == optuna.trial.TrialState.WAITING and copy.params == study.trials[silent.number].params


def test_a_heartbeat_that_cannot_reach_the_database_is_skipped_with_a_warning(tmp_path, monkeypatch) -> None:
    storage = study_storage(f"sqlite:///{tmp_path / 'study.db'}")
    assert isinstance(storage, ResilientRDBStorage) and storage.get_heartbeat_interval() == 60

    def refused(self, trial_id: int) -> None:
        raise sqlalchemy.exc.OperationalError("UPDATE", {}, Exception("connection refused"))

    monkeypatch.setattr(optuna.storages.RDBStorage, "record_heartbeat", refused)
    with pytest.warns(UserWarning, match="heartbeat of trial 7 skipped, the study's database is unreachable"):
        storage.record_heartbeat(7)


def test_study_options_refuse_what_would_fail_live_trials() -> None:
    with pytest.raises(ValueError, match="grace_period=5 must be longer than heartbeat_interval=5"):
        StudyOptions(heartbeat_interval=5, grace_period=5)
    with pytest.raises(ValueError, match="heartbeat_interval=0 must be at least 1 second"):
        StudyOptions(heartbeat_interval=0)
    with pytest.raises(ValueError, match="max_retry=-1"):
        StudyOptions(max_retry=-1)


def test_database_errors_are_found_behind_what_optuna_raised_while_handling_them() -> None:
    lost = sqlalchemy.exc.OperationalError("SELECT", {}, Exception("server closed the connection"))
    try:
        try:
            raise optuna.exceptions.StorageInternalError("An exception is raised during the commit.") from lost
        except optuna.exceptions.StorageInternalError:
            raise UnboundLocalError("cannot access local variable 'updated_state'") from None
    except UnboundLocalError as error:
        # `from None` hides the context from tracebacks, not from the chain.
        assert isinstance(database_error(error), optuna.exceptions.StorageInternalError)
        assert describe(database_error(error)).startswith("OperationalError: (builtins.Exception) server closed")
    assert database_error(ValueError("no database here")) is None


def test_urls_in_messages_hide_passwords_and_journals_are_not_databases() -> None:
    assert redacted("postgresql+psycopg2://user:secret@db:5432/s") == "postgresql+psycopg2://user:***@db:5432/s"
    assert redacted("not a url") == "not a url"
    assert is_database_url("sqlite:///s.db") and not is_database_url("logs/study.log")
