"""Where a study lives: RDB (SQLite, PostgreSQL, ...) or journal-file storages, and their heartbeats."""

from __future__ import annotations

import random
import time
import warnings
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState


def open_storage(url: str, heartbeat: dict | None = None) -> optuna.storages.BaseStorage:
    """An RDB URL (sqlite:///..., postgresql://...), a `.db`/`.sqlite` path, or `journal:PATH` / `PATH.log`."""
    url = str(url)
    if url.startswith("journal:") or (url.endswith(".log") and "://" not in url):
        path = Path(url.removeprefix("journal:")).expanduser().resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))
    if "://" not in url:
        url = f"sqlite:///{Path(url).expanduser().resolve()}"
    kwargs: dict[str, Any] = {}
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}  # several workers: wait for the lock
    with warnings.catch_warnings():  # heartbeats are "experimental" since optuna 2.9
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if heartbeat:
            retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=heartbeat["max_retry"])
            kwargs.update(heartbeat_interval=int(heartbeat["interval"]), grace_period=int(heartbeat["grace_period"]),
                          heartbeat_stale_trial_callback=retry)
        for attempt in range(5):  # workers starting together race to create the schema: the loser retries
            try:
                return optuna.storages.RDBStorage(url, **kwargs)
            except Exception as err:  # sqlalchemy IntegrityError / OperationalError (table exists, locked)
                if attempt == 4 or "sqlalchemy" not in type(err).__module__:
                    raise
                time.sleep(0.5 + random.random())
        raise AssertionError("unreachable")


def fail_stale(study: optuna.Study) -> None:
    """Fail (and, through the storage's callback, retry) RUNNING trials whose heartbeat is too old.

    A no-op where the storage keeps no heartbeat (optuna checks that itself)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def fail_trials(storage: optuna.storages.BaseStorage, study: optuna.Study, trials, error: str) -> list[int]:
    """Mark ``trials`` (RUNNING ones, left by a killed worker) FAILED with the user attribute ``error``."""
    study_id = storage.get_study_id_from_name(study.study_name)
    failed = []
    for t in trials:
        trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, t.number)
        storage.set_trial_user_attr(trial_id, "error", error)
        storage.set_trial_state_values(trial_id, TrialState.FAIL)
        failed.append(t.number)
    return failed


def resolve_study(study: str | None, storage: str | None) -> tuple[str, str]:
    """(storage URL, study name) from a .db / .log path, or a storage URL and an optional study name."""
    if storage is None:
        if study is None:
            raise ValueError("give --study (a study's .db or .log path, or its name with --storage)")
        path = Path(study)
        if path.is_file() or path.suffix in (".db", ".sqlite", ".sqlite3", ".log"):
            if not path.is_file():
                raise FileNotFoundError(f"study storage {path} not found")
            storage, study = (str(path) if path.suffix == ".log" else f"sqlite:///{path.resolve()}"), None
        else:
            default = Path("sweeps_out") / study / f"{study}.db"
            if not default.is_file():
                raise FileNotFoundError(f"{study!r} is not a .db/.log file and {default} does not exist: "
                                        "give --storage URL")
            storage = f"sqlite:///{default.resolve()}"
    names = optuna.study.get_all_study_names(open_storage(storage))
    if study is None:
        if len(names) != 1:
            raise ValueError(f"{storage} holds studies {names}: name one with --study")
        study = names[0]
    elif study not in names:
        raise ValueError(f"no study {study!r} in {storage}; it holds {names}")
    return storage, study
