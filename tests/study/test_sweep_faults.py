"""`vtp sweep` and `vtp report` refuse bad input in one line, exit 2, and touch nothing: a storage that cannot be
reached or whose driver is missing (the line shows no password), a python tag in a sweep file or a --set value
(never run), a key `vtp fit` does not take. Each test also checks that the sweep file and an existing study
database are byte for byte what they were, and that no study folder was made."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import optuna
import pytest
from cli.test_faults import error_line, folder_sha, sha256, vtp
from sqlalchemy.engine import make_url

from vtp.cli import main
from vtp.study.storage import open_storage

from conftest import CONF, free_port, missing_in_ci

PASSWORD = "S3cret-pw"
DEFINITION = f"""\
study:
  name: grid
  sampler: {{class_path: optuna.samplers.GridSampler}}
modalities:
  proprio: {CONF / "proprio.yaml"}
fixed:
  trainer.max_epochs: 1
space:
  modality: [proprio]
  model.init_args.network.latent_dim: [4, 8]
"""


def sweep_file(folder: Path, text: str = DEFINITION, name: str = "sweep.yaml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def study_db(out: Path) -> Path:
    """An existing study `grid` with one finished trial in ``out``/grid.db, as an earlier `vtp sweep` leaves it."""
    out.mkdir(parents=True)
    study = optuna.create_study(study_name="grid", storage=f"sqlite:///{out / 'grid.db'}")
    study.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=1.0))
    return out / "grid.db"


def refused(argv: list, capsys, prefix: str) -> str:
    """The one error line of `vtp ARGV`, which must exit 2 and print no password."""
    code, err = vtp(argv, capsys)
    assert code == 2, err
    assert PASSWORD not in err
    return error_line(err, prefix)


def unreachable(driver: str) -> str:
    """A PostgreSQL URL with a password, on a port of this machine where no server listens."""
    return f"postgresql{driver}://vtp:{PASSWORD}@127.0.0.1:{free_port()}/vtp"


def tables(url: str) -> list[str]:
    """The tables of the PostgreSQL database at ``url``."""
    import psycopg2

    connection = psycopg2.connect(url.replace("postgresql+psycopg2://", "postgresql://"))
    try:
        with connection.cursor() as cursor:
            cursor.execute("SELECT table_name FROM information_schema.tables WHERE table_schema = 'public'")
            return sorted(row[0] for row in cursor.fetchall())
    finally:
        connection.close()


# ----------------------------------------------------------------------------------------- storages


@pytest.mark.parametrize("driver", ["+psycopg2", ""])  # the documented form, and a bare postgresql://
@pytest.mark.parametrize("command", ["sweep", "report"])
def test_an_unreachable_server_is_one_line_naming_the_url_without_its_password(driver, command, tmp_path, capsys):
    if not driver and importlib.util.find_spec("psycopg") is None:
        missing_in_ci("psycopg (the driver of a bare postgresql:// URL) is not installed (pip install '.[postgres]')")
    definition, url = sweep_file(tmp_path), unreachable(driver)
    before = folder_sha(tmp_path)
    argv = (["sweep", "--config", definition, "--out", tmp_path / "out", "--set", f"data.init_args.root={tmp_path}",
             "--storage", url] if command == "sweep" else ["report", "--study", "grid", "--storage", url])
    line = refused(argv, capsys, f"vtp {command}: error:")
    shown = url.replace(PASSWORD, "***")
    assert line.startswith(f"vtp {command}: error: cannot connect to the study storage {shown}: ")
    assert "Connection refused" in line
    assert line.endswith(": start its server, or fix the URL (user, password, host, port, database)")
    assert folder_sha(tmp_path) == before and not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["sweep", "report"])
def test_a_driver_not_installed_is_named_with_what_to_install(command, tmp_path, capsys):
    if importlib.util.find_spec("pymysql") is not None:
        pytest.skip("pymysql is installed here: the missing driver of this test is not missing")
    definition, port = sweep_file(tmp_path), free_port()
    url = f"mysql+pymysql://vtp:{PASSWORD}@127.0.0.1:{port}/vtp"
    before = folder_sha(tmp_path)
    argv = (["sweep", "--config", definition, "--out", tmp_path / "out", "--storage", url, "--dry_run"]
            if command == "sweep" else ["report", "--study", "grid", "--storage", url])
    assert refused(argv, capsys, f"vtp {command}: error:") == (
        f"vtp {command}: error: study storage mysql+pymysql://vtp:***@127.0.0.1:{port}/vtp needs the driver pymysql, "
        "which is not installed (no module pymysql): install the Python package of the module pymysql")
    assert folder_sha(tmp_path) == before and not (tmp_path / "out").exists()


def test_the_dry_run_shows_the_storage_without_its_password(tmp_path, capsys):
    url = unreachable("+psycopg2")
    capsys.readouterr()
    assert main(["sweep", "--config", str(sweep_file(tmp_path)), "--storage", url, "--dry_run"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[-1].endswith(f"storage {url.replace(PASSWORD, '***')}") and PASSWORD not in out


def test_a_bare_postgresql_url_opens_with_the_postgres_extra(postgres_url, capsys):
    """SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3's: `vtp[postgres]` installs it beside psycopg2."""
    bare = postgres_url.replace("postgresql+psycopg2://", "postgresql://")
    if importlib.util.find_spec("psycopg") is None:
        missing_in_ci("psycopg is not installed (pip install '.[postgres]')")
    assert make_url(bare).get_driver_name() == "psycopg"
    # `vtp report` on a database no sweep has written: one line, and it adds no table to it
    line = refused(["report", "--study", "grid", "--storage", bare], capsys, "vtp report: error:")
    assert line.startswith(f"vtp report: error: study storage {bare} holds no Optuna study tables (")
    assert tables(postgres_url) == []
    assert isinstance(open_storage(bare), optuna.storages.RDBStorage)  # a sweep's open creates them
    optuna.create_study(study_name="grid", storage=open_storage(bare))
    assert refused(["report", "--study", "grid", "--storage", bare], capsys, "vtp report:") == \
        "vtp report: error: study 'grid' has no COMPLETE trial yet (no trials)"


def test_report_reads_only_a_storage_that_exists(tmp_path, capsys):
    for url, path in ((f"sqlite:///{tmp_path / 'typo.db'}", tmp_path / "typo.db"),
                      (f"journal:{tmp_path / 'no' / 'typo.log'}", tmp_path / "no" / "typo.log")):
        assert refused(["report", "--study", "grid", "--storage", url], capsys, "vtp report:") == (
            f"vtp report: error: study storage {path} not found: give the .db or .log file a sweep wrote, or its URL")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------- python tags


TAG = "tag:yaml.org,2002:python/object/apply:os.system"


@pytest.mark.parametrize("dry_run", [True, False])
def test_a_python_tag_in_the_sweep_file_is_refused_and_never_run(dry_run, tmp_path, capsys):
    marker = tmp_path / "ran"
    definition = sweep_file(tmp_path, DEFINITION.replace(
        "trainer.max_epochs: 1", f'trainer.max_epochs: !!python/object/apply:os.system ["touch {marker}"]'))
    db = study_db(tmp_path / "out")
    before = folder_sha(tmp_path)
    line = refused(["sweep", "--config", definition, "--out", tmp_path / "out", *(["--dry_run"] if dry_run else [])],
                   capsys, "vtp sweep:")
    assert line == (f"vtp sweep: error: {definition}: not valid YAML at line 7, column 23 (could not determine a "
                    f"constructor for the tag '{TAG}'): write the definition as plain YAML (no python tags)")
    assert not marker.exists() and folder_sha(tmp_path) == before and sha256(db) == before["out/grid.db"]


def test_a_python_tag_in_a_set_value_or_a_config_file_is_refused_and_never_run(tmp_path, capsys):
    marker = tmp_path / "ran"
    definition, db = sweep_file(tmp_path), study_db(tmp_path / "out")
    config = tmp_path / "evil.yaml"
    config.write_text(f'trainer:\n  max_epochs: !!python/object/apply:os.system ["touch {marker}"]\n')
    before = folder_sha(tmp_path)
    item = f'trainer.max_epochs=!!python/object/apply:os.system ["touch {marker}"]'
    assert refused(["sweep", "--config", definition, "--out", tmp_path / "out", "--set", item], capsys,
                   "vtp sweep:") == (f"vtp sweep: error: --set {item!r}: the value is not plain YAML (could not "
                                     f"determine a constructor for the tag '{TAG}')")
    evil = sweep_file(tmp_path, DEFINITION.replace("modalities:\n", f"config: {config}\nmodalities:\n"),
                      "evil_sweep.yaml")
    line = refused(["sweep", "--config", evil, "--out", tmp_path / "out"], capsys, "vtp sweep:")
    assert line.startswith(f"vtp sweep: error: {evil}: `vtp fit` refuses the config file(s) {config}, "
                           f"{CONF / 'proprio.yaml'} (modality proprio): ")
    assert f"could not determine a constructor for the tag '{TAG}'" in line
    assert not marker.exists() and folder_sha(tmp_path) == {**before, "evil_sweep.yaml": sha256(evil)}
    assert sha256(db) == before["out/grid.db"]


# ----------------------------------------------------------------------------------------- keys `vtp fit` refuses


@pytest.mark.parametrize("dry_run", [True, False])
@pytest.mark.parametrize("where, edit, named, reason", [
    ("fixed", ("trainer.max_epochs: 1", "trainer.max_epochs: 1\n  trainer.bogus: 1"), "fixed key trainer.bogus",
     "unrecognized arguments: --trainer.bogus 1"),
    ("space", ("  model.init_args.network.latent_dim: [4, 8]", "  model.init_args.network.latent_dim: [4, 8]\n"
               "  model.init_args.bogus: [1, 2]"), "space key model.init_args.bogus",
     "--model.init_args.bogus: not an option of vtp.model.PerceptionModule"),
    ("--set", None, "--set trainer.bogus", "unrecognized arguments: --trainer.bogus 2"),
])
def test_a_key_vtp_fit_does_not_take_is_refused_before_any_trial(where, edit, named, reason, dry_run, tmp_path,
                                                                   capsys):
    definition = sweep_file(tmp_path, DEFINITION.replace(*edit) if edit else DEFINITION)
    db = study_db(tmp_path / "out")
    before = folder_sha(tmp_path)
    argv = ["sweep", "--config", definition, "--out", tmp_path / "out", "--set", f"data.init_args.root={tmp_path}",
            *(["--set", "trainer.bogus=2"] if where == "--set" else []), *(["--dry_run"] if dry_run else [])]
    assert refused(argv, capsys, "vtp sweep:") == (
        f"vtp sweep: error: {definition}: {named}: `vtp fit` refuses it ({reason}); "
        "`vtp fit --help` lists the keys it takes")
    assert folder_sha(tmp_path) == before and sha256(db) == before["out/grid.db"]
    assert len(optuna.load_study(study_name="grid", storage=f"sqlite:///{db}").trials) == 1  # no trial added


def test_a_sweep_whose_keys_vtp_fit_takes_passes_the_dry_run(tmp_path, capsys):
    code, err = vtp(["sweep", "--config", sweep_file(tmp_path), "--set", f"data.init_args.root={tmp_path}",
                     "--dry_run"], capsys)
    assert code == 0, err
