"""experiments.replicate, cells and tables: the tables against hand-counted results and the
paper's printed figures, 'not run' cells, skipping finished cells, --cells, --dry-run, the
figure (bad inputs: tests/test_faults.py).
Nothing here trains or evaluates: the job and the evaluation are replaced by stand-ins."""

import json
import os

import numpy as np
import pytest

from experiments import evaluate, replicate, tables, train
from tfdp_jax.presets import PRESETS
from tfdp_jax.sim.tasks import TASKS


def results_of(outcomes, disturbance=0):
    """A results.json dict with one episode per (success, stage, reason, event) outcome."""
    episodes = []
    for seed, (success, stage, reason, event) in enumerate(outcomes):
        failure = None if success else {"reason": reason, "stage": stage}
        if event is not None:
            failure["event"] = event
        episodes.append({"seed": seed, "success": success, "stage": stage, "events": [],
                         "steps": 10, "failure": failure})
    success = [e["success"] for e in episodes]
    return {"seeds": list(range(len(episodes))), "success": success, "disturbance": disturbance,
            "success_rate": sum(success) / len(success), "episodes": episodes}


WIN = (True, 5, None, None)
DELETE = (False, 3, "wrong event", "delete")
LATE = (False, 0, "time limit", None)


def write_cell(out, name, outcomes, disturbance=0, max_steps=None):
    """The cell's results.json, its episodes of ``max_steps`` steps (default: the task's)."""
    folder = os.path.join(out, "cells", *name.split("/"))
    if disturbance:
        folder = os.path.join(folder, f"disturbed_{disturbance}")
    os.makedirs(folder, exist_ok=True)
    task_steps = TASKS[name.split("/")[0]].config_class().max_steps
    with open(os.path.join(folder, "results.json"), "w") as f:
        json.dump({**results_of(outcomes, disturbance), "max_steps": max_steps or task_steps}, f)
    return folder


def no_job(*_, **__):
    raise AssertionError("a finished cell was trained again")


# ---------------------------------------------------------------- the table writer


def test_table_i_counts_successes_sets_the_papers_figures_beside_and_groups_failures():
    clean = {"keyboard/dp/ddim": results_of([DELETE, WIN, DELETE, LATE]),
             "keyboard/tfdp/ddim": results_of([WIN] * 4)}
    lines = tables.table_i(clean, ["place_cube", "keyboard", "drawers"], "ddim").splitlines()
    assert lines[2] == ("| method | place_cube | paper | keyboard | paper | drawers | paper | "
                        "average | paper |")
    # 1 of 4 won; the paper's DP row: 16.67, 8.33, 8.33, average 11.11
    assert lines[4] == ("| DP | not run | 16.67 % | 25.00 % (1 / 4) | 8.33 % | not run | 8.33 % "
                        "| not run | 11.11 % |")
    assert lines[5] == ("| DP-HistAct | not run | 8.33 % | not run | 16.67 % | not run | 0.00 % "
                        "| not run | 8.33 % |")
    assert lines[7] == ("| TF-DP | not run | 91.67 % | 100.00 % (4 / 4) | 100.00 % | not run | "
                        "83.33 % | not run | 91.67 % |")
    assert "| keyboard/dp/ddim | stage 0 time limit x1; stage 3 wrong event (delete) x2 |" in lines
    assert "| keyboard/tfdp/ddim | none |" in lines
    assert "| drawers/tfdp_trace/ddim | not run |" in lines


def test_the_average_is_the_mean_of_the_tasks_rates_once_every_task_ran():
    clean = {"place_cube/dp/ddpm": results_of([WIN, LATE]),             # 50 %
             "keyboard/dp/ddpm": results_of([WIN, WIN, WIN, DELETE])}   # 75 %
    row = tables.table_i(clean, ["place_cube", "keyboard"], "ddpm").splitlines()[4]
    # (50 + 75) / 2 = 62.5 %, 4 of 6 trials; the paper's (16.67 + 8.33) / 2 = 12.50
    assert row == "| DP | 50.00 % (1 / 2) | 16.67 % | 75.00 % (3 / 4) | 8.33 % | 62.50 % (4 / 6) | 12.50 % |"


def test_table_ii_shows_the_disturbed_results_beside_the_papers_disturbed_figures():
    disturbed = {"drawers/tfdp_trace/ddim": results_of([WIN, LATE, LATE], disturbance=2)}
    lines = tables.table_ii(disturbed, ["drawers"], "ddim", 2).splitlines()
    assert "disturbance level 2" in lines[0]
    assert lines[4] == "| DP | not run | 8.33 % | not run | 8.33 % |"
    assert lines[5] == "| TF-DP (trace) | 33.33 % (1 / 3) | 58.33 % | 33.33 % (1 / 3) | 58.33 % |"
    assert len([line for line in lines if line.startswith("| TF-DP")]) == 2  # no DP-HistAct row


def test_q4_takes_the_papers_ddim_and_flow_figures_for_drawers_and_none_for_keyboard():
    clean = {"keyboard/tfdp/flow": results_of([WIN, LATE, WIN, WIN])}
    lines = tables.table_q4(clean, ["keyboard", "drawers"]).splitlines()
    assert lines[2] == "| task | policy | DDPM | paper | DDIM | paper | flow | paper |"
    assert lines[4] == ("| drawers | w/o TF (DP) | not run | 8.33 % (Table I) | not run | 0.00 % | "
                        "not run | 0.00 % |")
    assert lines[5] == ("| drawers | w/ TF (TF-DP) | not run | 83.33 % (Table I) | not run | "
                        "66.67 % | not run | 58.33 % |")
    assert lines[7] == ("| keyboard | w/ TF (TF-DP) | not run | 100.00 % (Table I) | not run | - | "
                        "75.00 % (3 / 4) | - |")


def test_q3_reads_benchmark_json_and_says_not_measured_without_it(tmp_path):
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert "| paper (RTX 5080), vs DP | reference | +36 % | - | +6.4 % |" in lines
    assert "| paper (RTX 5080), vs DP | reference | +107 % | - | +18 % |" in lines
    assert lines.count("| ours | not measured | not measured | not measured | not measured |") == 2

    infer = {"meta": {"benchmark": "infer_bench", "device": "GPU X"},
             "rows": [{"variant": "dp", "sampler": "ddim", "dtype": "float32", "image_size": 128, "chunk_ms": 10.0},
                      {"variant": "tfdp", "sampler": "ddim", "dtype": "float32", "image_size": 128, "chunk_ms": 11.0}]}
    memory = {"device": "GPU X", "config": {"preset": "paper", "batch": 32, "dtype": "float32", "image_size": 128},
              "results": [{"variant": "dp", "step_bytes": 2**30}, {"variant": "dp_histact", "step_bytes": 3 * 2**30}]}
    (tmp_path / "infer.json").write_text(json.dumps(infer))
    (tmp_path / "train.json").write_text(json.dumps(memory))
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert ("| ours: GPU X, ddim, float32, 128 px (infer.json) | 10.00 ms | not measured | "
            "not measured | 11.00 ms (+10.0 %) |") in lines
    assert ("| ours: GPU X, paper preset, batch 32, float32, 128 px (train.json) | 1,024 MiB | "
            "3,072 MiB (+200.0 %) | not measured | not measured |") in lines
    # bfloat16 rows with the weights cast once and, the baseline, at every step: kept apart
    cast = [{"variant": v, "sampler": "ddim", "dtype": "bfloat16", "image_size": 128, "chunk_ms": ms,
             "weights_cast": how} for v, how, ms in (("dp", "once", 8.0), ("dp", "every step", 12.0),
                                                      ("tfdp", "once", 8.5), ("tfdp", "every step", 13.0))]
    (tmp_path / "infer.json").write_text(json.dumps({**infer, "rows": cast}))
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert ("| ours: GPU X, ddim, bfloat16, weights cast once, 128 px (infer.json) | 8.00 ms | "
            "not measured | not measured | 8.50 ms (+6.2 %) |") in lines
    assert ("| ours: GPU X, ddim, bfloat16, weights cast every step, 128 px (infer.json) | 12.00 ms | "
            "not measured | not measured | 13.00 ms (+8.3 %) |") in lines
    # a row timed in rounds alternating with dp's (infer_bench's vs_dp) is quoted by its paired
    # ratio, not by the ratio of the two medians
    paired = [dict(row, vs_dp=0.02 if row["variant"] == "tfdp" else None) for row in cast]
    (tmp_path / "infer.json").write_text(json.dumps({**infer, "rows": paired}))
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert ("| ours: GPU X, ddim, bfloat16, weights cast once, 128 px (infer.json) | 8.00 ms | "
            "not measured | not measured | 8.50 ms (+2.0 %, paired) |") in lines
    # train_bench rows per way of computing the UNet's convolutions: a setting each
    both = [dict(row, conv_impl=impl, step_bytes=row["step_bytes"] * scale)
            for row in memory["results"] for impl, scale in (("xla", 1), ("matmul", 2))]
    (tmp_path / "train.json").write_text(json.dumps({**memory, "results": both}))
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert ("| ours: GPU X, paper preset, batch 32, float32, 128 px (train.json) | 1,024 MiB | "
            "3,072 MiB (+200.0 %) | not measured | not measured |") in lines
    assert ("| ours: GPU X, paper preset, batch 32, float32, convolutions as matmul, 128 px (train.json) "
            "| 2,048 MiB | 6,144 MiB (+200.0 %) | not measured | not measured |") in lines
    # rows with the UNet's convolutions as matmuls: a setting of their own beside XLA's
    matmul = [dict(row, conv_impl="matmul", chunk_ms=row["chunk_ms"] / 2) for row in paired]
    (tmp_path / "infer.json").write_text(json.dumps({**infer, "rows": paired + matmul}))
    lines = tables.table_q3(tables.read_benchmarks(str(tmp_path)), "b").splitlines()
    assert ("| ours: GPU X, ddim, bfloat16, weights cast once, 128 px (infer.json) | 8.00 ms | "
            "not measured | not measured | 8.50 ms (+2.0 %, paired) |") in lines
    assert ("| ours: GPU X, ddim, bfloat16, weights cast once, convolutions as matmul, 128 px (infer.json) "
            "| 4.00 ms | not measured | not measured | 4.25 ms (+2.0 %, paired) |") in lines


# ---------------------------------------------------------------- the command


def test_finished_cells_are_not_trained_again_and_the_tables_are_written(tmp_path, monkeypatch):
    out = str(tmp_path)
    for variant in ("dp", "dp_histact", "tfdp_trace", "tfdp"):
        write_cell(out, f"keyboard/{variant}/ddim", [WIN if variant == "tfdp" else LATE] * 3)
    monkeypatch.setattr(train, "run_job", no_job)
    monkeypatch.setattr(evaluate, "run_evaluation", no_job)
    assert replicate.main(["--tables", "1", "--tasks", "keyboard", "--preset", "quick",
                           "--eval-seeds", "3", "--out", out]) == 0
    markdown = (tmp_path / "tables.md").read_text()
    assert "| TF-DP | 100.00 % (3 / 3) | 100.00 % | 100.00 % (3 / 3) | 100.00 % |" in markdown
    assert "| DP | 0.00 % (0 / 3) | 8.33 % | 0.00 % (0 / 3) | 8.33 % |" in markdown
    record = json.loads((tmp_path / "tables.json").read_text())
    assert record["table_i"]["keyboard/tfdp/ddim"]["ours"]["successes"] == 3
    assert record["table_i"]["keyboard/dp/ddim"]["ours"]["failures"] == {"stage 0 time limit": 3}
    assert record["table_i"]["keyboard/dp/ddim"]["paper_pct"] == 8.33
    assert record["eval_seeds"] == [0, 1, 2] and record["core"] == "ddim"


def test_results_of_another_time_limit_do_not_count_as_finished(tmp_path, monkeypatch):
    """Evaluated with --eval-max-steps 270: finished for a rerun with 270, not for one with the
    task's 180, whose tables would otherwise mix the two limits."""
    write_cell(str(tmp_path), "keyboard/tfdp/ddim", [WIN] * 3, max_steps=270)
    monkeypatch.setattr(train, "run_job", no_job)
    options = ["--tables", "1", "--cells", "keyboard/tfdp", "--preset", "quick", "--eval-seeds", "3",
               "--out", str(tmp_path)]
    assert replicate.main([*options, "--eval-max-steps", "270"]) == 0
    assert json.loads((tmp_path / "tables.json").read_text())["eval_max_steps"] == 270
    with pytest.raises(AssertionError, match="trained again"):
        replicate.main(options)


def test_a_cell_whose_run_lost_its_last_checkpoint_is_resumed_and_evaluated_again(tmp_path, monkeypatch):
    """Killed between its final results (step 10) and its final checkpoint: with the run's
    latest checkpoint at step 5 the cell is not finished (a disturbed evaluation of the latest
    checkpoint would not be of the results' network); with step 10 saved, it is."""
    from tfdp_jax.policy import SMOKE, Normalizer, Policy
    from tfdp_jax.training import TrainConfig, write_run_files

    out = str(tmp_path)
    folder = write_cell(out, "keyboard/tfdp/ddim", [WIN] * 3)
    results = json.loads(open(os.path.join(folder, "results.json")).read())
    (tmp_path / "cells" / "keyboard" / "tfdp" / "ddim" / "results.json").write_text(
        json.dumps({**results, "checkpoint_step": 10}))
    run = os.path.join(out, "runs", "keyboard", "tfdp_ddim")
    bounds = np.zeros(4, np.float32), np.ones(4, np.float32)
    normalizer = Normalizer(action_low=bounds[0], action_high=bounds[1], ee_pos_low=bounds[0][:3],
                            ee_pos_high=bounds[1][:3])
    write_run_files(run, Policy(normalizer=normalizer, config=SMOKE, action_dim=4), TrainConfig())
    os.makedirs(os.path.join(run, "checkpoints", "5"))
    jobs = []
    monkeypatch.setattr(train, "run_job", lambda policy, config, folder, **_: jobs.append(folder) or (0, None))
    options = ["--tables", "1", "--cells", "keyboard/tfdp", "--preset", "quick", "--eval-seeds", "3",
               "--out", out]
    assert replicate.main(options) == 0 and jobs == [run]
    os.makedirs(os.path.join(run, "checkpoints", "10"))
    jobs.clear()
    assert replicate.main(options) == 0 and jobs == []


def test_a_failed_cell_leaves_the_others_to_run_and_an_interrupt_stops_them(tmp_path, monkeypatch):
    for first_code, runs, code in ((2, 2, 2), (130, 1, 130)):
        jobs = []

        def job(policy, config, folder, **_):
            jobs.append(folder)
            return (first_code if len(jobs) == 1 else 0), None

        monkeypatch.setattr(train, "run_job", job)
        assert replicate.main(["--tables", "1", "--cells", "keyboard/dp", "keyboard/tfdp", "--preset",
                               "quick", "--eval-seeds", "3", "--out", str(tmp_path)]) == code
        assert len(jobs) == runs


def test_results_of_other_seeds_do_not_count_as_finished(tmp_path, monkeypatch):
    write_cell(str(tmp_path), "keyboard/tfdp/ddim", [WIN] * 3)
    monkeypatch.setattr(train, "run_job", no_job)
    with pytest.raises(AssertionError, match="trained again"):
        replicate.main(["--tables", "1", "--cells", "keyboard/tfdp", "--preset", "quick",
                        "--eval-seeds", "4", "--out", str(tmp_path)])


def test_results_of_another_camera_do_not_count_as_finished_and_the_tilt_reaches_the_job(tmp_path,
                                                                                          monkeypatch):
    write_cell(str(tmp_path), "keyboard/tfdp/ddim", [WIN] * 3)  # no scene: the straight-down camera
    jobs = []

    def job(*_, **kwargs):
        jobs.append(kwargs["global_camera_tilt"])
        return 1, None

    monkeypatch.setattr(train, "run_job", job)
    flags = ["--tables", "1", "--cells", "keyboard/tfdp", "--preset", "quick", "--eval-seeds", "3",
             "--out", str(tmp_path)]
    assert replicate.main(flags + ["--global-camera-tilt", "0"]) == 0 and jobs == []
    assert replicate.main(flags + ["--global-camera-tilt", "45"]) == 1 and jobs == [45.0]
    with pytest.raises(SystemExit):
        replicate.main(flags + ["--global-camera-tilt", "-5"])


def test_a_cell_with_its_clean_results_is_only_evaluated_disturbed(tmp_path, monkeypatch):
    out = str(tmp_path)
    write_cell(out, "keyboard/tfdp/ddim", [WIN, WIN])
    calls = []

    def disturbed_evaluation(run, seeds, sampler=None, **options):
        calls.append((run, seeds, sampler, options["disturbance"]))
        write_cell(out, "keyboard/tfdp/ddim", [WIN, LATE], disturbance=options["disturbance"])
        assert options["out_dir"] == os.path.join(out, "cells", "keyboard", "tfdp", "ddim", "disturbed_2")

    monkeypatch.setattr(train, "run_job", no_job)
    monkeypatch.setattr(evaluate, "run_evaluation", disturbed_evaluation)
    assert replicate.main(["--tables", "2", "--cells", "keyboard/tfdp/ddim", "--disturbance", "2",
                           "--preset", "quick", "--eval-seeds", "2", "--out", out]) == 0
    assert calls == [(os.path.join(out, "runs", "keyboard", "tfdp_ddim"), [0, 1], None, 2)]
    assert "| TF-DP | not run | 91.67 % | 50.00 % (1 / 2) | 91.67 % |" in (tmp_path / "tables.md").read_text()


def test_a_table_ii_cell_evaluates_disturbed_in_its_training_job_and_not_again(tmp_path, monkeypatch):
    out = str(tmp_path)
    jobs = []

    def job(policy, config, run, **options):
        evaluation = options["evaluation"]
        jobs.append((policy.variant, evaluation.out, evaluation.disturbed))
        write_cell(out, f"keyboard/{policy.variant}/ddim", [WIN, WIN])
        for level, _ in evaluation.disturbed:  # what the job's final evaluation writes
            write_cell(out, f"keyboard/{policy.variant}/ddim", [WIN, LATE], disturbance=level)
        return 0, None

    monkeypatch.setattr(train, "run_job", job)
    monkeypatch.setattr(evaluate, "run_evaluation", no_job)
    assert replicate.main(["--tables", "1,2", "--cells", "keyboard/tfdp", "keyboard/dp_histact",
                           "--disturbance", "2", "--preset", "quick", "--eval-seeds", "2", "--out", out]) == 0
    cell = os.path.join(out, "cells", "keyboard")
    # DP-HistAct is not in Table II: its job evaluates clean only
    assert sorted(jobs) == [("dp_histact", f"{cell}/dp_histact/ddim", ()),
                            ("tfdp", f"{cell}/tfdp/ddim", ((2, f"{cell}/tfdp/ddim/disturbed_2"),))]
    assert "| TF-DP | not run | 91.67 % | 50.00 % (1 / 2) | 91.67 % |" in (tmp_path / "tables.md").read_text()


def test_cells_picks_by_pattern_and_each_core_gets_its_network(tmp_path, monkeypatch):
    jobs = []

    def recorded_job(policy, config, out, **options):
        jobs.append((policy.variant, policy.sampler, out, options["evaluation"].sampler,
                     options["evaluation"].out, options["resume"]))
        return 0, None

    monkeypatch.setattr(train, "run_job", recorded_job)
    out = str(tmp_path)
    assert replicate.main(["--tables", "1,q4", "--cells", "keyboard/tfdp", "drawers/dp/fl*",
                           "--preset", "quick", "--eval-seeds", "2", "--out", out]) == 0
    run, cell = os.path.join(out, "runs"), os.path.join(out, "cells")
    # quick trains ddim: the ddpm cell samples that network with DDPM; flow has its own network
    assert jobs == [
        ("tfdp", "ddim", f"{run}/keyboard/tfdp_ddim", None, f"{cell}/keyboard/tfdp/ddim", True),
        ("tfdp", "ddim", f"{run}/keyboard/tfdp_ddim", "ddpm", f"{cell}/keyboard/tfdp/ddpm", True),
        ("tfdp", "flow", f"{run}/keyboard/tfdp_flow", None, f"{cell}/keyboard/tfdp/flow", True),
        ("dp", "flow", f"{run}/drawers/dp_flow", None, f"{cell}/drawers/dp/flow", True)]
    assert "| keyboard | w/ TF (TF-DP) | not run |" in (tmp_path / "tables.md").read_text()


def test_the_paper_preset_trains_ddpm_and_samples_it_with_ddim_too():
    from experiments.cells import network

    assert (network("ddim", "ddpm"), network("ddpm", "ddpm"), network("flow", "ddpm")) == ("ddpm", "ddpm", "flow")
    assert network("ddpm", "flow") == "ddpm"  # tables at flow: the diffusion cells train ddpm


def test_dry_run_lists_the_cells_and_runs_and_writes_nothing(tmp_path, monkeypatch, capsys):
    out = str(tmp_path)
    write_cell(out, "drawers/dp/ddim", [WIN])
    write_cell(out, "drawers/tfdp/ddim", [WIN])
    monkeypatch.setattr(train, "run_job", no_job)
    monkeypatch.setattr(evaluate, "run_evaluation", no_job)
    assert replicate.main(["--tables", "1,2", "--tasks", "drawers", "--preset", "quick",
                           "--eval-seeds", "1", "--out", out, "--dry-run"]) == 0
    lines = capsys.readouterr().err.splitlines()
    listed = {line.split()[0]: " ".join(line.split()[1:]) for line in lines if line.startswith("drawers/")}
    assert listed == {"drawers/dp/ddim": "to run: disturbed_1",
                      "drawers/dp_histact/ddim": "to run: clean",
                      "drawers/tfdp_trace/ddim": "to run: clean + disturbed_1",
                      "drawers/tfdp/ddim": "to run: disturbed_1"}
    assert "0 of 4 cells finished" in lines[-1]
    assert sorted(os.listdir(out)) == ["cells"]  # no tables, no runs


def test_the_figure_draws_dp_beside_tfdp_from_paths_npz_and_is_skipped_without_matplotlib(
        tmp_path, monkeypatch, capsys):
    import sys

    out = str(tmp_path)
    folder = write_cell(out, "keyboard/dp/ddim", [WIN, LATE])
    tcp = np.zeros((2, 6, 3), np.float32)
    tcp[:, :, 0] = np.linspace(0.3, 0.5, 6)
    np.savez(os.path.join(folder, "paths.npz"), seeds=np.arange(2, dtype=np.int32),
             success=np.array([True, False]), steps=np.array([6, 4], np.int32), tcp_path=tcp)
    monkeypatch.setattr(train, "run_job", no_job)
    flags = ["--tables", "1", "--tasks", "keyboard", "--cells", "keyboard/dp", "--preset", "quick",
             "--eval-seeds", "2", "--out", out]
    assert replicate.main(flags) == 0
    with open(tmp_path / "fig4_keyboard.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    os.remove(tmp_path / "fig4_keyboard.png")
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    assert replicate.main(flags) == 0
    assert "skipped the fig4 figures (matplotlib is missing: pip install -e '.[viz]')" in capsys.readouterr().err
    assert (tmp_path / "tables.md").exists() and not (tmp_path / "fig4_keyboard.png").exists()


def test_collect_only_gathers_each_chosen_tasks_demonstrations_once_and_trains_nothing(tmp_path, monkeypatch,
                                                                                        capsys):
    collected = []

    def dataset(task, data_root, policy, config, episodes, image_size, tilt):
        collected.append((task, data_root, policy.image_size, config.seed, episodes, image_size, tilt))
        return os.path.join(data_root, task)

    monkeypatch.setattr(train, "job_dataset", dataset)
    monkeypatch.setattr(train, "run_job", no_job)
    monkeypatch.setattr(evaluate, "run_evaluation", no_job)
    out = str(tmp_path / "out")
    assert replicate.main(["--tables", "1,2", "--cells", "keyboard/dp", "keyboard/tfdp", "drawers/tfdp",
                           "--preset", "smoke", "--data-root", str(tmp_path / "data"), "--eval-seeds", "2",
                           "--out", out, "--collect-only"]) == 0
    smoke = PRESETS["smoke"]
    assert collected == [
        (task, str(tmp_path / "data"), smoke.policy.image_size, smoke.train.seed, train.SMOKE_EPISODES, None, 0.0)
        for task in ("keyboard", "drawers")]  # the registry's order, each task once
    assert not os.path.exists(out)

    def fails(error):
        def dataset(*args):
            raise error
        return dataset

    for error, code in ((ValueError("bad cache"), 2), (OSError("disk full"), 1), (KeyboardInterrupt(), 130)):
        monkeypatch.setattr(train, "job_dataset", fails(error))
        assert replicate.main(["--tables", "1", "--cells", "keyboard/dp", "--preset", "smoke",
                               "--data-root", str(tmp_path / "data"), "--out", out, "--collect-only"]) == code
        said = capsys.readouterr().err
        assert (f"error: {error}" if code != 130 else "interrupted: the keyboard demonstrations") in said


def test_the_job_collects_what_collect_only_collects(tmp_path, monkeypatch):
    """run_job takes its demonstrations from job_dataset, as --collect-only does, and job_dataset
    fills in the job's defaults: the training seed, the policy's image size, the task's count."""
    calls = []
    monkeypatch.setattr(train, "task_dataset", lambda *args: calls.append(args) or "data/x")
    smoke = PRESETS["smoke"]
    train.job_dataset("keyboard", "data", smoke.policy, smoke.train)
    train.job_dataset("drawers", "data", smoke.policy, smoke.train, 3, 64, 45.0)
    demonstrations = TASKS["keyboard"].demonstrations
    assert calls == [("keyboard", "data", smoke.train.seed, smoke.policy.image_size, demonstrations, 0.0),
                     ("drawers", "data", smoke.train.seed, 64, 3, 45.0)]

    def stop(*args):
        calls.append(args)
        raise ValueError("stand-in: no collection")

    monkeypatch.setattr(train, "job_dataset", stop)
    assert train.run_job(smoke.policy, smoke.train, str(tmp_path / "run"), task="drawers", data_root="data",
                         episodes=3, image_size=64, global_camera_tilt=45.0)[0] == 2
    assert calls[-1] == ("drawers", "data", smoke.policy, smoke.train, 3, 64, 45.0)
