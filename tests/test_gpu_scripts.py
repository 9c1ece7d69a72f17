"""experiments/keyboard_gpu.sh, experiments/replicate_gpu.sh and benchmarks/gpu_suite.sh build the
commands their headers document: each GPU call costs minutes of device time, so a wrong flag must
show here, on the CPU, not there. A stand-in ``python`` on PATH records the command instead of
running it; the real parser (``experiments.train``'s, ``experiments.replicate``'s, each bench's
``parse_args``) then reads it back."""

import dataclasses
import importlib
import json
import os
import pathlib
import shlex
import subprocess
import sys
import time

from experiments import cells, replicate, train
from tfdp_jax.presets import PRESETS

REPO = pathlib.Path(__file__).resolve().parent.parent
SCRIPT = REPO / "experiments" / "keyboard_gpu.sh"
SUITE = REPO / "benchmarks" / "gpu_suite.sh"
REPLICATE = REPO / "experiments" / "replicate_gpu.sh"


def _run_script(tmp_path, *args, env=None, script=SCRIPT):
    """Runs ``script`` in ``tmp_path`` with a ``python`` that appends its argv (as JSON) to
    ``commands.jsonl`` and its ``XLA_FLAGS`` to ``xla_flags.txt``; returns the recorded argv lists."""
    shim = tmp_path / "bin" / "python"
    shim.parent.mkdir(exist_ok=True)
    shim.write_text(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -c "
                    "'import json, os, sys; open(\"commands.jsonl\", \"a\").write(json.dumps(sys.argv[1:]) + \"\\n\"); "
                    "open(\"xla_flags.txt\", \"a\").write(os.environ.get(\"XLA_FLAGS\", \"\") + \"\\n\")' "
                    '"$@"\n')
    shim.chmod(0o755)
    environ = {name: value for name, value in os.environ.items() if name != "EVAL_SEEDS"}
    environ.update(PATH=f"{shim.parent}{os.pathsep}{environ['PATH']}", **(env or {}))
    subprocess.run(["bash", str(script), *args], cwd=tmp_path, env=environ, check=True, timeout=60)
    lines = (tmp_path / "commands.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def _train_args(argv):
    assert argv[:2] == ["-m", "experiments.train"]
    return train.parse_args(argv[2:])


def test_long_applies_the_overrides_names_them_in_the_folder_and_takes_the_seeds(tmp_path):
    (argv,) = _run_script(tmp_path, "long", "200", "tfdp", "256", "270",
                          "policy.horizon=16", "policy.n_action_steps=8", env={"EVAL_SEEDS": "0-47"})
    args = _train_args(argv)
    policy, config = train.build_configs(args)
    assert (policy.variant, policy.horizon, policy.n_action_steps) == ("tfdp", 16, 8)
    assert (config.epochs, config.batch_size) == (200.0, 256)
    assert args.out == "runs/keyboard_gpu_tfdp_b256_200ep_horizon16_n_action_steps8"
    assert train.evaluation_seeds(args) == list(range(48))
    assert train.curve_epochs(args.eval_epochs) == (50.0, 100.0, 150.0)
    assert args.eval_max_steps == 270 and not args.resume


def test_long_without_overrides_keeps_the_gpu_preset_and_resumes_a_started_run(tmp_path):
    run = tmp_path / "runs" / "keyboard_gpu_dp_b256_150ep"
    run.mkdir(parents=True)
    (run / "training_data.json").write_text("{}")
    (argv,) = _run_script(tmp_path, "long", "150", "dp")
    args = _train_args(argv)
    policy, _ = train.build_configs(args)
    assert policy == dataclasses.replace(PRESETS["gpu"].policy, variant="dp")
    assert args.out == "runs/keyboard_gpu_dp_b256_150ep" and args.resume
    assert train.evaluation_seeds(args) == list(range(24))


def test_long_with_a_tilted_camera_collects_and_evaluates_with_it_in_its_own_folder(tmp_path):
    (argv,) = _run_script(tmp_path, "long", "150", "tfdp_trace", env={"GLOBAL_CAMERA_TILT": "45"})
    args = _train_args(argv)
    assert args.global_camera_tilt == 45.0 and args.task == "keyboard"
    assert args.out == "runs/keyboard_gpu_tfdp_trace_b256_150ep_tilt45"
    plain = tmp_path / "plain"
    plain.mkdir()
    (argv,) = _run_script(plain, "long", "150", "tfdp_trace")
    assert _train_args(argv).global_camera_tilt == 0.0
    assert _train_args(argv).out == "runs/keyboard_gpu_tfdp_trace_b256_150ep"
    spelled = tmp_path / "spelled"
    (spelled / "runs").mkdir(parents=True)
    (argv,) = _run_script(spelled, "parallel", str(int(time.time()) + 60), "150 tfdp_trace",
                          env={"GLOBAL_CAMERA_TILT": "45.0"})
    assert _train_args(argv).out == "runs/keyboard_gpu_tfdp_trace_b256_150ep_tilt45"
    assert [path.name for path in (spelled / "runs").glob("long_*.log")] == ["long_150_tfdp_trace_tilt45.log"]


def test_parallel_starts_every_spec_with_its_own_log(tmp_path):
    (tmp_path / "runs").mkdir()
    until = int(time.time()) + 60
    commands = _run_script(tmp_path, "parallel", str(until),
                           "100 tfdp 256 270 policy.rendering.focus_floor=0.5", "100 dp")
    assert sorted(_train_args(argv).out for argv in commands) == [
        "runs/keyboard_gpu_dp_b256_100ep", "runs/keyboard_gpu_tfdp_b256_100ep_focus_floor0.5"]
    floors = sorted(train.build_configs(_train_args(argv))[0].rendering.focus_floor for argv in commands)
    assert floors == [0.3, 0.5]  # the gpu preset's, and the override's
    logs = sorted(path.name for path in (tmp_path / "runs").glob("long_*.log"))
    assert logs == ["long_100_dp.log", "long_100_tfdp_256_270_policy.rendering.focus_floor=0.5.log"]


def _bench_commands(tmp_path, part):
    """(bench module, its parsed options) of every bench that ``gpu_suite.sh OUT part`` runs."""
    out = tmp_path / "out"
    runs = []
    for argv in _run_script(tmp_path, str(out), part, script=SUITE):
        assert argv[0] == "-m" and argv[1].startswith("benchmarks."), argv
        args = importlib.import_module(argv[1]).parse_args(argv[2:])
        assert pathlib.Path(args.json).parent == out, args.json
        runs.append((argv[1], args))
    return runs


def test_every_part_of_the_gpu_suite_passes_its_benches_options_they_accept(tmp_path):
    benches = {}
    for part in ("kernels", "train", "short", "profile", "latency", "chunks", "eval", "graphs"):
        (tmp_path / part).mkdir()
        benches[part] = _bench_commands(tmp_path / part, part)
    assert [module for module, _ in benches["kernels"]] == [
        "benchmarks.field_bench", "benchmarks.infer_bench", "benchmarks.sim_bench"]
    assert [(args.batch, args.dtype) for _, args in benches["train"]] == [
        (32, "float32"), (32, "bfloat16"), (256, "bfloat16")]
    assert [module for module, _ in benches["short"]] == [
        "benchmarks.conv_bench", "benchmarks.film_bench", "benchmarks.infer_bench", "benchmarks.field_bench"]
    conv = benches["short"][0][1]
    assert (conv.preset, conv.parts, conv.batch, conv.dtype, conv.chunk_dtype, conv.quick) == (
        "gpu", ["chunk", "train"], 256, "bfloat16", "float32", False)
    assert [module for module, _ in benches["latency"]] == (  # short's but conv_bench, within 10 minutes
        [module for module, _ in benches["short"][1:]] + ["benchmarks.profile_bench"])
    (profile,) = [args for _, args in benches["profile"]]
    assert profile.variants == ["dp", "tfdp"] and profile.parts == ["chunk", "train"]
    assert benches["latency"][-1][1].variants == ["tfdp"]
    ((module, chunks),) = benches["chunks"]
    assert module == "benchmarks.infer_bench" and chunks.variants == ["dp", "tfdp"]
    assert (chunks.samplers, chunks.dtypes, chunks.conv_impls) == (
        ["ddim", "ddpm", "flow"], ["float32", "bfloat16"], ["xla", "matmul"])
    ((module, evaluation),) = benches["eval"]
    assert module == "benchmarks.eval_bench" and evaluation.seeds == [24, 256]
    assert [pathlib.Path(args.json).name for _, args in benches["graphs"]] == [
        "infer_gpu_graphs_default.json", "infer_gpu_graphs_off.json", "infer_gpu_graphs_loops.json"]
    assert all(args.variants == ["tfdp"] and args.samplers == ["ddim"] and args.unroll == [1, 10]
               for _, args in benches["graphs"])


def test_the_graphs_part_runs_each_command_buffer_setting_in_its_own_process(tmp_path):
    """XLA reads XLA_FLAGS once, when a process starts its backend: each setting is one bench
    process, the caller's own flags kept before it."""
    _run_script(tmp_path, str(tmp_path / "out"), "graphs", env={"XLA_FLAGS": "--xla_dump_to=dumps"},
                script=SUITE)
    default, off, loops = (tmp_path / "xla_flags.txt").read_text().splitlines()
    assert default == "--xla_dump_to=dumps"
    assert off == "--xla_dump_to=dumps --xla_gpu_enable_command_buffer="
    kinds = loops.split("--xla_gpu_enable_command_buffer=")[1].split()[0].split(",")
    assert {"WHILE", "CONDITIONAL", "FUSION"} <= set(kinds) and loops.startswith("--xla_dump_to=dumps ")


def test_the_suite_logs_drop_the_warp_import_notices_but_keep_kernel_names_with_warp_in_them(tmp_path):
    """MuJoCo prints "Failed to import warp" at import; a profile's kernel names hold
    "warpgroupsize", and its log must keep them."""
    shim = tmp_path / "bin" / "python"
    shim.parent.mkdir()
    shim.write_text("#!/bin/sh\necho 'Failed to import warp: No module named warp'\n"
                    "echo 'Failed to import mujoco_warp: No module named warp'\n"
                    "echo '| cudnn-conv.1 | sm90_xmma_wgrad_warpgroupsize1x1x1 |'\n")
    shim.chmod(0o755)
    environ = dict(os.environ, PATH=f"{shim.parent}{os.pathsep}{os.environ['PATH']}")
    subprocess.run(["bash", str(SUITE), str(tmp_path / "out"), "profile"], cwd=tmp_path, env=environ,
                   check=True, timeout=60)
    log = (tmp_path / "out" / "profile_gpu.log").read_text().splitlines()
    assert log == ["| cudnn-conv.1 | sm90_xmma_wgrad_warpgroupsize1x1x1 |"]


def test_an_unknown_gpu_suite_part_is_refused_with_the_known_ones(tmp_path):
    result = subprocess.run(["bash", str(SUITE), str(tmp_path), "everything"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert "kernels, train, short, profile, latency, chunks, eval or graphs" in result.stderr


def test_replicate_gpu_runs_each_pattern_in_its_own_logged_process_with_the_options(tmp_path):
    until = int(time.time()) + 60
    options = ["--tables", "1,2", "--tasks", "keyboard", "--eval-seeds", "24", "--preset", "gpu",
               "--epochs", "150"]
    (tmp_path / "keyboard" / "tfdp_folder").mkdir(parents=True)  # what the shell would glob 'keyboard/tfdp*' to
    commands = _run_script(tmp_path, str(until), "keyboard/dp,keyboard/tfdp*", *options, script=REPLICATE)
    parser = replicate.build_parser()
    planned = cells.plan(["1", "2"], ["keyboard"], "ddim")
    collect = parser.parse_args(commands[0][2:])  # first, one process collects for every pattern
    assert collect.collect_only and collect.cells == ["keyboard/dp", "keyboard/tfdp*"]
    chosen = []
    for argv in commands[1:]:
        assert argv[:2] == ["-m", "experiments.replicate"]
        args = parser.parse_args(argv[2:])
        assert (args.tables, args.tasks, args.eval_seeds, args.preset, args.epochs) == (
            "1,2", "keyboard", "24", "gpu", 150.0) and not args.collect_only
        chosen.append([cell.name for cell in cells.select(planned, args.cells)])
    assert sorted(chosen) == [["keyboard/dp/ddim"], ["keyboard/tfdp_trace/ddim", "keyboard/tfdp/ddim"]]
    logs = sorted(path.name for path in (tmp_path / "runs").glob("replicate_*.log"))
    assert logs == ["replicate_keyboard_dp.log", "replicate_keyboard_tfdp_.log"]


def test_replicate_gpu_refuses_a_time_that_has_passed(tmp_path):
    result = subprocess.run(["bash", str(REPLICATE), str(int(time.time()) - 1), "keyboard/dp"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "has passed" in result.stderr
    assert not (tmp_path / "runs").exists()
