"""Where a study lives: RDB (SQLite, PostgreSQL, ...) or journal-file storages, and their heartbeats.

A storage is checked and connected once when it is opened: a malformed URL, a driver not installed or a server
not reached is a StorageError of one line that names the URL (its password as ***) and what to do."""

from __future__ import annotations

import random
import re
import time
import warnings
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy
from optuna.trial import TrialState
from sqlalchemy.engine import URL, make_url

# the pip install that brings a driver SQLAlchemy loads for a URL's dialect, by the driver's name
DRIVER_INSTALLS = {"psycopg2": "pip install 'vtp[postgres]'", "psycopg": "pip install 'vtp[postgres]'"}
CONNECT_TIMEOUT_S = 30  # a PostgreSQL server that does not answer is reported, not waited on for minutes
STORAGE_FORMS = "sqlite:///PATH, postgresql://USER:PASSWORD@HOST/DB, journal:PATH, or a .db or .log path"


class StorageError(ValueError):
    """A study storage that cannot be used: a malformed URL, a driver not installed, a server not reached, a
    file to read that is not there."""


def shown(url: str) -> str:
    """``url`` as it may be printed: an RDB URL's password as ***."""
    if "://" not in url:
        return url
    try:
        return make_url(url).render_as_string(hide_password=True)
    except sqlalchemy.exc.ArgumentError:  # not a URL SQLAlchemy parses: hide what stands where a password would
        return re.sub(r"(://[^:/@]*:)[^@]*@", r"\1***@", url)


def _first_line(err: BaseException) -> str:
    """A database error's own message, first line: the DBAPI's, without SQLAlchemy's statement and link."""
    if isinstance(err, optuna.exceptions.StorageInternalError) and err.__cause__ is not None:
        err = err.__cause__
    text = str(getattr(err, "orig", None) or err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def check_url(url: str) -> URL:
    """An RDB URL parsed, its dialect known and its driver importable; StorageError naming what is missing."""
    try:
        parsed = make_url(url)
        dialect = parsed.get_dialect()
    except (sqlalchemy.exc.ArgumentError, sqlalchemy.exc.NoSuchModuleError) as err:
        raise StorageError(f"study storage {shown(url)} is not a storage URL SQLAlchemy reads ({_first_line(err)}): "
                           f"give {STORAGE_FORMS}") from None
    try:
        dialect.import_dbapi()
    except ImportError as err:
        driver = parsed.get_driver_name()
        fix = DRIVER_INSTALLS.get(driver) or f"install the Python package of the module {err.name or driver}"
        raise StorageError(f"study storage {shown(url)} needs the driver {driver}, which is not installed "
                           f"(no module {err.name or driver}): {fix}") from None
    return parsed


def check_storage(url: str) -> None:
    """What can be checked of a storage without touching it (an RDB URL's form and driver); StorageError."""
    if "://" in str(url):
        check_url(str(url))


def _connect(url: str, engine_kwargs: dict) -> None:
    """Connect to the storage once: StorageError with the server's own reason where that fails."""
    kwargs = dict(engine_kwargs)
    if make_url(url).get_backend_name() == "postgresql":
        kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT_S, **kwargs.get("connect_args", {})}
    engine = sqlalchemy.create_engine(url, **kwargs)
    try:
        with engine.connect():
            pass
    except sqlalchemy.exc.SQLAlchemyError as err:
        raise StorageError(f"cannot connect to the study storage {shown(url)}: {_first_line(err)}: start its "
                           "server, or fix the URL (user, password, host, port, database)") from None
    finally:
        engine.dispose()


def _existing(path: Path, create: bool) -> Path:
    """``path``, its folder made where the storage may be created; StorageError where it must exist and does not."""
    if not create and not path.is_file():
        raise StorageError(f"study storage {path} not found: give the .db or .log file a sweep wrote, or its URL")
    if create:
        path.parent.mkdir(parents=True, exist_ok=True)
    return path


def open_storage(url: str, heartbeat: dict | None = None, create: bool = True) -> optuna.storages.BaseStorage:
    """An RDB URL (sqlite:///..., postgresql://...), a `.db`/`.sqlite` path, or `journal:PATH` / `PATH.log`;
    ``create=False`` (a reader) opens only a storage that exists, and adds no file or table to it."""
    url = str(url)
    if url.startswith("journal:") or (url.endswith(".log") and "://" not in url):
        path = _existing(Path(url.removeprefix("journal:")).expanduser().resolve(), create)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))
    if "://" not in url:
        url = f"sqlite:///{Path(url).expanduser().resolve()}"
    check_url(url)
    kwargs: dict[str, Any] = {"skip_table_creation": not create}
    if url.startswith("sqlite:///"):
        _existing(Path(url.removeprefix("sqlite:///")), create)
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}  # several workers: wait for the lock
    _connect(url, kwargs.get("engine_kwargs", {}))
    with warnings.catch_warnings():  # heartbeats are "experimental" since optuna 2.9
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if heartbeat:
            retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=heartbeat["max_retry"])
            kwargs.update(heartbeat_interval=int(heartbeat["interval"]), grace_period=int(heartbeat["grace_period"]),
                          heartbeat_stale_trial_callback=retry)
        for attempt in range(5):  # workers starting together race to create the schema: the loser retries
            try:
                return optuna.storages.RDBStorage(url, **kwargs)
            # IntegrityError / OperationalError (table exists, locked), or optuna's wrapping of one
            except (sqlalchemy.exc.SQLAlchemyError, optuna.exceptions.StorageInternalError) as err:
                if attempt == 4 or not create:
                    what = "holds no Optuna study tables" if not create else "could not be set up"
                    raise StorageError(f"study storage {shown(url)} {what} ({_first_line(err)})") from None
                time.sleep(0.5 + random.random())
            except RuntimeError as err:  # optuna: a table schema of another Optuna version
                raise StorageError(f"study storage {shown(url)}: {_first_line(err)}") from None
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
    """(storage URL, study name) from a .db / .log path, or a storage URL and an optional study name; the
    storage must exist (a reader adds nothing to it)."""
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
    names = optuna.study.get_all_study_names(open_storage(storage, create=False))
    if study is None:
        if len(names) != 1:
            raise ValueError(f"{shown(storage)} holds studies {names}: name one with --study")
        study = names[0]
    elif study not in names:
        raise ValueError(f"no study {study!r} in {shown(storage)}; it holds {names}")
    return storage, study
