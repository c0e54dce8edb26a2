"""The command line refuses an option the run would not use, as the API does
(``policies.training.unused_option``): ``pumpsched train`` and ``pumpsched experiment
objective``, in-process, before any work (the data directory named does not exist, so a
check that came after reading it would answer with that error instead); the defaults of
``train``'s flags are TrainConfig's, in one place."""

import contextlib
import io
from dataclasses import MISSING, fields

import pytest

import policies.training
from app.cli import EXIT_INPUT, build_parser, main
from app.cli.train import config_defaults
from policies.training import TrainConfig
from simulator.errors import InputError

NO_DATA = "needs manifest.json and operation.parquet"


@pytest.fixture
def no_training(monkeypatch):
    """``train`` must not start: the option's error comes first."""

    def refused(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(policies.training, "train", refused)


def run_train(tmp_path, capsys, *flags):
    out = tmp_path / "run"
    status = main(["train", *flags, "--steps", "5", "--data", str(tmp_path / "missing"),
                   "--out", str(out)])  # fmt: skip
    assert not out.exists()
    return status, capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--algo", "rem", "--k", "5"],
         "--k 5: rem with pi1 does not use it (only simil-rem with pi1 or pi2); leave it out"),
        (["--algo", "rem", "--rho", "1"],
         "--rho 1.0: rem with pi1 does not use it (only simil-rem (any reward)); leave it out"),
        (["--algo", "bc", "--fbc-quantile", "15"],
         "--fbc-quantile 15.0: bc with pi1 does not use it (only fbc with pi1 or pi2)"),
        (["--algo", "topr", "--fbc-quantile", "15"], "--fbc-quantile 15.0: topr with pi1"),
        (["--algo", "fbc", "--behaviour-steps", "8"],
         "--behaviour-steps 8: fbc with pi1 does not use it (only topr with pi1 or pi2)"),
        (["--algo", "simil-rem", "--reward", "energy", "--subsample", "30"],
         "--subsample 30: simil-rem with energy does not use it (only simil-rem with pi1 or "
         "pi2)"),
        (["--algo", "simil-rem", "--k", "5", "--k-days", "3"],
         "--k-days 3: unused, --k 5 fixes k: the held-out days choose it otherwise; leave it "
         "out"),
        (["--algo", "simil-rem", "--k", "5", "--k-candidates", "1,3"],
         "--k-candidates [1, 3]: unused, --k 5 fixes k"),
        (["--algo", "fbc", "--learning-rate", "0.001"],
         "--learning-rate 0.001: fbc with pi1 does not use it"),
        (["--algo", "rem", "--reward", "energy", "--target-tau", "0.01",
          "--target-update-interval", "100"],
         "--target-update-interval 100: unused, --target-tau 0.01 > 0 moves the target "
         "network softly"),
        (["--algo", "rem", "--reward", "energy", "--sets", "operators", "--fill-from", "9"],
         "--fill-from 9.0: unused, it applies to the fill set, not among --sets (operators)"),
    ],
)  # fmt: skip
def test_train_refuses_an_option_the_run_does_not_use(flags, message, tmp_path, capsys,
                                                      no_training):  # fmt: skip
    status, err = run_train(tmp_path, capsys, *flags)
    assert status == EXIT_INPUT == 2
    assert err.startswith(f"pumpsched: error: {message}")
    assert NO_DATA not in err


@pytest.mark.parametrize(
    "flags",
    [
        ["--algo", "simil-rem", "--k", "5", "--subsample", "30", "--rho", "0"],
        ["--algo", "simil-rem", "--k-candidates", "1,3", "--k-days", "2"],
        ["--algo", "fbc", "--fbc-quantile", "15"],
        ["--algo", "topr", "--behaviour-steps", "8"],
        ["--algo", "rem", "--k", "auto"],  # auto is the default: asks for nothing
        ["--algo", "rem", "--reward", "energy", "--target-tau", "0.01", "--n-step", "4"],
    ],
)
def test_train_takes_an_option_the_run_uses_and_reaches_the_data(flags, tmp_path, capsys):
    status, err = run_train(tmp_path, capsys, *flags)
    assert status == 2 and NO_DATA in err
    assert "leave it out" not in err


def test_a_flag_not_given_leaves_trainconfigs_default(tmp_path, monkeypatch):
    """The run that starts: the flags given, every other field at TrainConfig's default."""
    seen = []

    def stop(data, out, config, **kwargs):
        seen.append(config)
        raise InputError("stopped before training")

    monkeypatch.setattr(policies.training, "train", stop)
    for algo, flags, given in [
        ("simil-rem", ["--k", "7", "--subsample", "30"], {"k": 7, "subsample": 30}),
        ("fbc", ["--fbc-quantile", "15"], {"fbc_quantile": 15.0}),
        ("rem", [], {}),
    ]:
        assert main(["train", "--algo", algo, *flags, "--steps", "5", "--data", "d",
                     "--out", str(tmp_path / algo)]) == 2  # fmt: skip
        assert seen.pop() == TrainConfig(algo=algo, steps=5, **given)


def test_the_help_shows_trainconfigs_defaults():
    """Taken from policies.choices (``--help`` imports no torch: tests/test_cli_imports.py),
    they are the dataclass's own."""
    defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    shown = config_defaults()
    assert set(shown) == {"rho", "k", "k_candidates", "k_days", "subsample", "fbc_quantile",
                          "behaviour_steps"}  # fmt: skip
    assert shown == {name: defaults[name] for name in shown}
    help_text = io.StringIO()
    with contextlib.redirect_stdout(help_text), pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    text = " ".join(help_text.getvalue().split())
    for flag, shown in [
        ("--rho R", f"default {defaults['rho']:g})"),
        ("--k K", "default auto: chosen by the k selection"),
        ("--k-candidates LIST", f"(default {','.join(map(str, defaults['k_candidates']))})"),
        ("--k-days D", f"(default {defaults['k_days']})"),
        ("--subsample MIN", f"(default {defaults['subsample']})"),
        ("--fbc-quantile Q", f"top Q % (default {defaults['fbc_quantile']:g})"),
        ("--behaviour-steps N", f"(default {defaults['behaviour_steps']}: --steps)"),
    ]:
        start = text.index(f"{flag} ", text.index("options:"))
        assert shown in text[start : start + 160], flag
    assert "{default}" not in text


def run_objective(tmp_path, capsys, *flags):
    out = tmp_path / "grid"
    status = main(["experiment", "objective", *flags, "--steps", "5", "--seeds", "1",
                   "--workers", "0", "--data", str(tmp_path / "missing"),
                   "--out", str(out)])  # fmt: skip
    assert not out.exists()
    return status, capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--algos", "rem,bc", "--target-tau", "0.01"],
         "--target-tau 0.01: bc with energy does not use it (only dqn, ddqn, rem, bcq, cql "
         "with pi1 or pi2; dqn, ddqn, rem, bcq, cql, simil-rem with energy or cost); leave it "
         "out (--algos bc: every learner of the grid gets the settings; train it in a grid of "
         "its own)"),
        (["--target-tau", "0.01", "--target-update-interval", "100"],
         "--target-update-interval 100: unused, --target-tau 0.01 > 0 moves the target "
         "network softly: no hard copy is made; leave it out\n"),
        (["--select-every", "0", "--select-days", "5"],
         "--select-days 5: unused, --select-every 0 makes no candidate to play the days"),
    ],
)  # fmt: skip
def test_experiment_objective_refuses_a_setting_a_run_does_not_use(flags, message, tmp_path,
                                                                    capsys):  # fmt: skip
    status, err = run_objective(tmp_path, capsys, *flags)
    assert status == 2 and err.startswith(f"pumpsched: error: {message}")
    assert NO_DATA not in err


def test_experiment_objective_takes_settings_every_run_uses(tmp_path, capsys):
    status, err = run_objective(tmp_path, capsys, "--target-tau", "0.01", "--n-step", "4")
    assert status == 2 and NO_DATA in err
    # the grid's own checks keep their messages
    status, err = run_objective(tmp_path, capsys, "--algos", "rem,sac", "--target-tau", "0.01")
    assert status == 2 and "--algos 'rem,sac': expected names among" in err
