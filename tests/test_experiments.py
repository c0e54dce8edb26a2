"""The sweep commands end to end on four weeks: tables from the runs, the winner, resume, Ray.

``study sampling`` and ``experiment paper`` run small configurations (20 updates, one
evaluation day) on the session's generated set relabelled into a train week, two test
weeks and an evaluation week; every figure of their tables is computed again here from
the per-run results and the stored per-day evaluations.
"""

import argparse
import json
import shutil
import statistics
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from app.experiments import (
    add_experiment_commands,
    mean_curve,
    mean_std,
    sampling_runs,
    sampling_winner,
    winner_line,
)
from policies.training import train
from simulator.dataset import write_dataset
from simulator.errors import InputError

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
STUDY = ["study", "sampling", "--algo", "rem", "--reward", "pi1", "--steps", "20",
         "--log-every", "5", "--checkpoint-every", "10", "--eval-days", "1"]  # fmt: skip


def run_cli(argv):
    parser = argparse.ArgumentParser()
    add_experiment_commands(parser.add_subparsers())
    args = parser.parse_args([str(a) for a in argv])
    args.handler(args)


def study_cli(data, out, strategies, seeds, workers, *extra):
    """``study sampling`` of the small configuration: 20 updates of REM Π1, 1 evaluation day."""
    run_cli([*STUDY, "--strategies", strategies, "--seeds", seeds, "--data", data, "--out", out,
             "--workers", workers, *extra])  # fmt: skip


def load(path):
    return json.loads(path.read_text())


def same_totals(a, b):
    """Totals of two evaluations, wall times left out."""
    strip = {"seconds"}
    return {k: v for k, v in a.items() if k not in strip} == {
        k: v for k, v in b.items() if k not in strip
    }


def same_weights(a, b):
    x = torch.load(a / "policy.pt", weights_only=True)["weights"]
    y = torch.load(b / "policy.pt", weights_only=True)["weights"]
    return x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)


@pytest.fixture(scope="module")
def small_set(generated, tmp_path_factory):
    """Four weeks: days 0–6 train, 7–20 test, 21–27 the evaluation split."""
    frame = generated.frame.copy()
    day = np.arange(len(frame)) // 1440
    frame["split"] = np.where(day < 7, "train", np.where(day < 21, "test", "eval"))
    path = tmp_path_factory.mktemp("sweep") / "set"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    return path


@pytest.fixture(scope="module")
def study(small_set, tmp_path_factory):
    """uniform and nstep × seeds 0, 1 on two local worker processes."""
    out = tmp_path_factory.mktemp("study") / "out"
    study_cli(small_set, out, "uniform,nstep", 2, 2)
    return out


def test_the_study_table_is_the_mean_and_std_of_its_runs(study):
    summary = load(study / "study.json")
    assert [r["name"] for r in summary["runs"]] == [
        "uniform-s0",
        "uniform-s1",
        "nstep-s0",
        "nstep-s1",
    ]
    assert summary["days"] == 1 and summary["first_day"] == "2019-04-22"
    markdown = (study / "study.md").read_text()
    for row in summary["table"]:
        strategy = row["strategy"]
        runs = [load(study / "runs" / f"{strategy}-s{s}" / "result.json") for s in (0, 1)]
        for run in runs:
            # the headline figure from the stored per-day table: corrected vs recorded
            days = pd.read_parquet(study / "runs" / run["name"] / "evaluation-days.parquet")
            corrected, recorded = days["corrected_energy_kwh"].sum(), days["recorded_energy_kwh"]
            pct = 100 * (corrected - recorded.sum()) / recorded.sum()
            assert run["evaluation"]["energy_vs_recorded_pct"] == pytest.approx(pct)
            assert [p["step"] for p in run["learning_curve"]] == [5, 10, 15, 20]
            assert run["q_sample"] == 512 and run["q_abs_mean"] > 0
            assert run["training"]["status"] == "trained" and run["training"]["seconds"] > 0
        energy = [r["evaluation"]["energy_vs_recorded_pct"] for r in runs]
        assert row["energy_vs_recorded_pct"]["mean"] == pytest.approx(statistics.fmean(energy))
        assert row["energy_vs_recorded_pct"]["std"] == pytest.approx(statistics.stdev(energy))
        q = [r["q_abs_mean"] for r in runs]
        assert row["q_abs_mean"]["mean"] == pytest.approx(statistics.fmean(q))
        assert row["q_abs_mean"]["std"] == pytest.approx(statistics.stdev(q))
        violating = [r["evaluation"]["violating_days"] for r in runs]
        assert row["violating_days"]["mean"] == pytest.approx(statistics.fmean(violating))
        assert row["violating_runs"] == sum(v > 0 for v in violating)
        missed = [r["evaluation"]["quality_missed_days"] for r in runs]
        assert row["quality_missed_days"]["mean"] == pytest.approx(statistics.fmean(missed))
        cell = f"{statistics.fmean(energy):+.2f} ± {statistics.stdev(energy):.2f}"
        assert f"| {strategy} | {cell} |" in markdown
    # the winner, by the rule, by hand
    table = {row["strategy"]: row for row in summary["table"]}
    clean = [s for s, row in table.items() if row["violating_runs"] == 0]
    if clean:
        expected = min(clean, key=lambda s: table[s]["energy_vs_recorded_pct"]["mean"])
    else:
        expected = min(
            table,
            key=lambda s: (
                table[s]["violating_days"]["mean"],
                table[s]["energy_vs_recorded_pct"]["mean"],
            ),
        )
    assert summary["winner"]["strategy"] == expected
    assert f"Winner: **{expected}**" in markdown
    assert (study / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_winner_rule():
    def row(name, energies, violations):
        return {
            "strategy": name,
            "energy_vs_recorded_pct": mean_std(energies),
            "violating_days": mean_std(violations),
            "violating_runs": sum(v > 0 for v in violations),
        }

    table = [
        row("uniform", [-1.0, -3.0], [0, 0]),
        row("gsil", [-9.0, -9.0], [0, 2]),
        row("nstep", [-4.0, -2.0], [0, 0]),
        row("age", [-3.0, -2.0], [0, 0]),
    ]
    winner = sampling_winner(table)
    # gsil saves most but broke a limit in one run: nstep (−3 %) wins, 0.5 pp below age
    # (−2.5 %) and 1 pp below uniform (−2 %)
    assert winner["strategy"] == "nstep" and winner["rule"] == "lowest energy without violations"
    assert winner["margin_vs_uniform_pp"] == pytest.approx(1.0)
    assert winner["ranking"] == ["nstep", "age", "uniform", "gsil"] and winner["tied_with"] == []
    assert winner["runner_up"] == "age" and winner["margin_vs_runner_up_pp"] == pytest.approx(0.5)
    every = [row("uniform", [-1.0], [3]), row("per", [-5.0], [4]), row("td", [2.0], [3])]
    winner = sampling_winner(every)
    assert winner["strategy"] == "uniform" and winner["rule"].startswith("fewest violating")
    assert winner["margin_vs_uniform_pp"] is None and winner["runner_up"] == "td"
    assert winner["tied_with"] == []
    # equal on violations and energy: the table's order decides, and the tie is named
    tie = sampling_winner([row("per", [-1.0], [3]), row("uniform", [-1.0], [3])])
    assert tie["strategy"] == "per" and tie["tied_with"] == ["uniform"]
    assert "tied with uniform" in winner_line(tie)
    assert mean_std([1.0, None, 3.0]) == {"mean": 2.0, "std": pytest.approx(2**0.5), "n": 2}
    steps, values = mean_curve(
        [[{"step": 1, "loss": 1.0}, {"step": 2, "loss": 3.0}], [{"step": 2, "loss": 5.0}]], "loss"
    )
    assert steps == [2] and values == [4.0]


def test_a_killed_sweep_continues_without_retraining(study, small_set, tmp_path):
    out = tmp_path / "out"
    runs = {r.name: r for r in sampling_runs("rem", "pi1", ["uniform", "nstep"], 2, 20, 5, 10)}
    # uniform-s0 finished (result stored); uniform-s1 trained but killed while evaluating
    for name in ("uniform-s0", "uniform-s1"):
        shutil.copytree(study / "runs" / name, out / "runs" / name)  # copy2: mtimes kept
    (out / "runs" / "uniform-s1" / "result.json").unlink()
    policies = {
        n: (out / "runs" / n / "policy.pt").stat().st_mtime_ns for n in ("uniform-s0", "uniform-s1")
    }

    class KilledError(Exception):
        pass

    def kill_at(step_to_die):
        def progress(step, figures):
            if step == step_to_die:
                raise KilledError

        return progress

    # nstep-s0 killed after its checkpoint at 10, nstep-s1 before its first one
    for name, step in (("nstep-s0", 15), ("nstep-s1", 3)):
        with pytest.raises(KilledError):
            train(small_set, out / "runs" / name, runs[name].config, progress=kill_at(step))
    assert (out / "runs" / "nstep-s0" / "checkpoint.pt").exists()
    assert not (out / "runs" / "nstep-s1" / "checkpoint.pt").exists()

    study_cli(small_set, out, "uniform,nstep", 2, 0)
    resumed = {r["name"]: r for r in load(out / "study.json")["runs"]}
    status = {n: (r["training"]["status"], r["cached"]) for n, r in resumed.items()}
    assert status == {
        "uniform-s0": ("skipped", True),
        "uniform-s1": ("skipped", False),
        "nstep-s0": ("resumed", False),
        "nstep-s1": ("restarted", False),
    }
    assert resumed["nstep-s0"]["training"]["resumed_from_step"] == 10
    for name, mtime in policies.items():  # not trained again
        assert (out / "runs" / name / "policy.pt").stat().st_mtime_ns == mtime
        lines = (out / "runs" / name / "metrics.jsonl").read_text()
        assert lines == (study / "runs" / name / "metrics.jsonl").read_text()
    records = [
        json.loads(line)
        for line in (out / "runs" / "nstep-s0" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["step"] for r in records if r["kind"] == "train"] == [5, 10, 15, 20]
    assert [r["kind"] for r in records][-1] == "value_check"  # once, at the end
    # and the results are those of the unbroken sweep (run on the process pool)
    whole = {r["name"]: r for r in load(study / "study.json")["runs"]}
    for name, run in resumed.items():
        assert same_totals(run["evaluation"], whole[name]["evaluation"]), name
        assert run["q_abs_mean"] == whole[name]["q_abs_mean"]
        assert run["learning_curve"] == whole[name]["learning_curve"]
        assert same_weights(out / "runs" / name, study / "runs" / name)

    def table(folder):
        rows = load(folder / "study.json")["table"]
        return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in rows]

    assert table(out) == table(study)
    # a run directory of another configuration is refused, not overwritten
    with pytest.raises(InputError, match="another configuration"):
        study_cli(small_set, out, "uniform", 1, 0, "--steps", 30)


def test_a_failed_task_is_named_and_the_others_finish(study, small_set, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(study / "runs" / "uniform-s0", out / "runs" / "uniform-s0")
    (out / "runs" / "uniform-s0" / "result.json").unlink()  # to be evaluated again
    foreign = out / "runs" / "uniform-s1"
    foreign.mkdir()
    (foreign / "run.json").write_text('{"config": {"algo": "bcq"}}')
    with pytest.raises(InputError, match=r"1 of 2 tasks failed \(uniform-s1\).*another config"):
        study_cli(small_set, out, "uniform", 2, 0)
    assert (out / "runs" / "uniform-s0" / "result.json").exists()
    assert (foreign / "run.json").read_text() == '{"config": {"algo": "bcq"}}'
    assert not (out / "study.json").exists()


def test_ray_tasks_give_the_local_results(study, small_set, tmp_path):
    """The same run as a Ray task gives the process pool's result.

    Ray 2.61 has no local mode any more (``ray.init(local_mode=True)`` raises): this starts
    a Ray instance of one CPU on this machine (``--ray local``), whose worker process
    imports torch and the simulator afresh; one run keeps that affordable.
    """
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    study_cli(small_set, out, "uniform", 1, 1, "--ray", "local")  # uniform-s0 only
    summary = load(out / "study.json")
    assert summary["executor"] == "ray local"
    whole = {r["name"]: r for r in load(study / "study.json")["runs"]}
    for run in summary["runs"]:
        assert run["training"]["status"] == "trained"
        assert same_totals(run["evaluation"], whole[run["name"]]["evaluation"])
        assert run["q_abs_mean"] == whole[run["name"]]["q_abs_mean"]
        assert same_weights(out / "runs" / run["name"], study / "runs" / run["name"])
    assert [r["name"] for r in summary["runs"]] == ["uniform-s0"]


def test_the_paper_grid_report_and_rho_table(small_set, tmp_path):
    out = tmp_path / "paper"
    run_cli(["experiment", "paper", "--seeds", 1, "--steps", 10, "--rhos", "0,1", "--k", 3,
             "--k-days", 2, "--log-every", 5, "--checkpoint-every", 5, "--eval-days", 1,
             "--data", small_set, "--out", out, "--workers", 0])  # fmt: skip
    experiment = load(out / "experiment.json")
    report = load(out / "report" / "report.json")
    runs = {r["name"]: r for r in experiment["runs"]}
    assert set(runs) == {
        f"{a}-{r}-s0" for a in ("rem", "bcq", "simil-rem") for r in ("pi1", "pi2")
    } | {"simil-rem-pi1-rho0-s0"}
    for name in ("simil-rem-pi1-s0", "simil-rem-pi1-rho0-s0"):
        simil = runs[name]["training"]["notes"]["simil"]
        assert simil["k"] == 3 and simil["rho"] == (0.0 if "rho0" in name else 1.0)
    assert runs["rem-pi1-s0"]["replay"] == "per"
    # Table 2: one seed, so the mean is the run's figure and the std 0; the paper beside it
    rows = {(row["algo"], row["reward"]): row for row in report["table_2_energy_vs_real_world"]}
    assert experiment["table_2"] == report["table_2_energy_vs_real_world"]
    assert set(rows) == {(a, r) for a in ("rem", "bcq", "simil-rem") for r in ("pi1", "pi2")} | {
        ("simil-rem ρ=0", "pi1")
    }
    optimum = pd.read_parquet(out / "baselines" / "optimum" / "evaluation-days.parquet")
    for name, run in runs.items():
        key = (run["algo"], run["reward"]) if "rho" not in name else ("simil-rem ρ=0", "pi1")
        stats = rows[key]["energy_vs_real_world_pct"]
        assert stats == {"mean": run["evaluation"]["energy_vs_recorded_pct"], "std": 0.0, "n": 1}
        days = pd.read_parquet(out / "runs" / name / "evaluation-days.parquet")
        lowest = optimum["energy_kwh"].sum()
        gap = 100 * (days["corrected_energy_kwh"].sum() - lowest) / lowest
        assert report["policies"][name]["gap_to_optimum_pct"] == pytest.approx(gap)
    assert rows[("bcq", "pi2")]["paper_pct"] == [-1.40, 3.33]
    # the ρ table: ρ = 1 is the main grid's run
    rho = {row["rho"]: row for row in experiment["rho_sensitivity"]}
    assert rho[1.0]["runs"] == ["simil-rem-pi1-s0"] and rho[0.0]["runs"] == [
        "simil-rem-pi1-rho0-s0"
    ]
    for value, name in ((0.0, "simil-rem-pi1-rho0-s0"), (1.0, "simil-rem-pi1-s0")):
        assert (
            rho[value]["energy_vs_real_world_pct"]["mean"]
            == (runs[name]["evaluation"]["energy_vs_recorded_pct"])
        )
        assert rho[value]["gap_to_optimum_pct"]["mean"] == pytest.approx(
            report["policies"][name]["gap_to_optimum_pct"]
        )
    # the baselines: the record and the optimum on the same day
    assert experiment["recorded"]["days"] == 1 and experiment["optimum"]["feasible_days"] == 1
    assert experiment["optimum"]["energy_kwh"] <= experiment["recorded"]["energy_kwh"]
    assert experiment["best_policy"] == report["table_3_action_shares_pct"]["best_policy"]
    assert experiment["best_policy"] in runs
    markdown = (out / "experiment.md").read_text()
    assert "| bcq | pi2 |" in markdown and "-1.40 ± 3.33" in markdown
    assert "simil-rem ρ=0" in (out / "report" / "report.html").read_text()


def test_the_rho_runs_can_take_fewer_seeds_and_their_table_the_same_ones():
    from app.experiments import paper_runs, rho_table

    names = [run.name for run in paper_runs(3, 10, (0.0, 1.0, 5.0), rho_seeds=2)]
    assert len(names) == 3 * 2 * 3 + 2 * 2
    assert [n for n in names if "rho" in n] == [
        "simil-rem-pi1-rho0-s0", "simil-rem-pi1-rho0-s1",
        "simil-rem-pi1-rho5-s0", "simil-rem-pi1-rho5-s1",
    ]  # fmt: skip

    def result(name, seed, group, energy, rho=None):
        labels = {"group": group, **({} if rho is None else {"rho": rho})}
        evaluation = {"energy_vs_recorded_pct": energy, "violating_days": 0}
        return {"name": name, "seed": seed, "algo": "simil-rem", "reward": "pi1",
                "labels": labels, "evaluation": evaluation, "q_abs_mean": 1.0}  # fmt: skip

    runs = [result(f"simil-rem-pi1-s{s}", s, "main", -1.0 - s) for s in range(3)]
    runs += [result(f"simil-rem-pi1-rho0-s{s}", s, "rho", 2.0 + s, 0.0) for s in range(2)]
    rows = {row["rho"]: row for row in rho_table(runs, (0.0, 1.0), rho_seeds=2)}
    assert rows[1.0]["runs"] == ["simil-rem-pi1-s0", "simil-rem-pi1-s1"]  # seed 2 left out
    assert rows[1.0]["energy_vs_real_world_pct"]["mean"] == pytest.approx(-1.5)
    assert rows[0.0]["energy_vs_real_world_pct"]["mean"] == pytest.approx(2.5)
    every = {row["rho"]: row for row in rho_table(runs, (0.0, 1.0))}
    assert every[1.0]["energy_vs_real_world_pct"]["n"] == 3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--strategies", "uniform,lifo"], "unknown lifo"),
        (["--strategies", "per,td"], "same strategy"),
        (["--seeds", 0], "--seeds 0"),
        (["--eval-days", 9], "only 7 complete days"),
        (["--workers", -1], "--workers -1"),
    ],
)
def test_bad_study_input_is_refused(small_set, tmp_path, argv, message):
    options = {"--strategies": "uniform", "--seeds": 1, "--workers": 0}
    options.update(dict(zip(argv[::2], argv[1::2], strict=True)))
    flags = [x for pair in options.items() for x in pair]
    with pytest.raises(InputError, match=message):
        run_cli([*STUDY, *flags, "--data", small_set, "--out", tmp_path / "o"])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rhos", "0,-1"], "--rhos"),
        (["--k", "zero"], "--k 'zero'"),
        (["--replay", "lifo"], "--replay 'lifo'"),
        (["--rho-seeds", "0"], "--rho-seeds 0"),
    ],
)
def test_bad_paper_input_is_refused(small_set, tmp_path, argv, message):
    with pytest.raises(InputError, match=message):
        run_cli(
            [
                "experiment",
                "paper",
                "--steps",
                5,
                *argv,
                "--data",
                small_set,
                "--out",
                tmp_path / "o",
            ]
        )


def test_the_commands_load_without_torch_or_ray():
    code = "import sys, app.experiments; print(sorted({'torch', 'ray'} & set(sys.modules)))"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"
