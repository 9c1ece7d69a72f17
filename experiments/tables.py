"""The replicate's tables, shaped like the paper's, beside the paper's own figures.

    Table I    methods x tasks (the paper's Task 1-3: place_cube, keyboard, drawers, the
               registry's order) and their average: our success % (successes / trials) and the
               paper's figure (``TaskSpec.paper_table_i``); below it each cell's failures by the
               stage reached and the reason (``failure_cells``)
    Table II   the same for (dp, tfdp_trace, tfdp) evaluated with the visual disturbance
               (``TaskSpec.paper_table_ii``)
    Q4         (drawers, keyboard) x (w/o TF: dp, w/ TF: tfdp) x cores (DDPM, DDIM, flow); the
               paper's figures are its Q4 table (``TaskSpec.paper_q4``, drawers) and, for DDPM,
               its Table I
    Q3         per variant: chunk latency and training memory from benchmark JSON
               (``read_benchmarks``) beside the paper's ratios to DP (``PAPER_Q3``)

Every writer takes results dicts (``results.json``, ``tfdp_jax.eval.summary``) keyed by cell name
('keyboard/tfdp/ddim'); a cell without results shows 'not run', a figure the paper does not give
'-'. Nothing here runs or reads a policy.
"""

from __future__ import annotations

import glob
import json
import os
from collections.abc import Mapping, Sequence

from experiments.cells import Q4_TASKS, Q4_VARIANTS, TABLE_I_VARIANTS, TABLE_II_VARIANTS, Cell
from tfdp_jax.diffusion import KINDS
from tfdp_jax.sim.tasks import TASKS

METHODS = {"dp": "DP", "dp_histact": "DP-HistAct", "tfdp_trace": "TF-DP (trace)", "tfdp": "TF-DP"}
CORES = {"ddpm": "DDPM", "ddim": "DDIM", "flow": "flow"}
NOT_RUN, NOT_MEASURED, NO_FIGURE = "not run", "not measured", "-"

PAPER_Q3 = {
    "device": "RTX 5080",
    "inference_vs_dp_pct": {"dp_histact": 36.0, "tfdp": 6.4},  # "+0.02 s action chunk (+6.4 %)"
    "training_memory_vs_dp_pct": {"dp_histact": 107.0, "tfdp": 18.0},
    "field_rendering_ms": 1.2,
}
"""The paper's efficiency figures (its efficiency figure and the text of Q3): ratios to DP in %, none for
TF-DP (trace); the absolute times and memory are given only as a figure."""


def failure_counts(results: dict) -> dict[str, int]:
    """{'stage 3 wrong event (delete)': 2, ...}: the failed episodes of a results dict, counted
    by the stage reached, the reason and (for a wrong event) the event."""
    counts: dict[str, int] = {}
    for episode in results["episodes"]:
        failure = episode["failure"]
        if failure is None:
            continue
        what = f"stage {failure['stage']} {failure['reason']}"
        if "event" in failure:
            what += f" ({failure['event']})"
        counts[what] = counts.get(what, 0) + 1
    return dict(sorted(counts.items()))


def failure_cells(results: dict) -> str:
    """'stage 0 time limit x1; stage 3 wrong event (delete) x2' (or 'none')."""
    return "; ".join(f"{what} x{n}" for what, n in failure_counts(results).items()) or "none"


def _rate(results: dict | None) -> str:
    if results is None:
        return NOT_RUN
    wins, trials = sum(results["success"]), len(results["success"])
    return f"{100 * wins / trials:.2f} % ({wins} / {trials})"


def _paper(figure: float | None, note: str = "") -> str:
    return NO_FIGURE if figure is None else f"{figure:.2f} %{note}"


def _average(rows: list[dict | None]) -> str:
    """The mean of the tasks' success rates and the pooled successes / trials; 'not run' unless
    every task ran."""
    if not rows or any(r is None for r in rows):
        return NOT_RUN
    rate = sum(sum(r["success"]) / len(r["success"]) for r in rows) / len(rows)
    wins, trials = sum(sum(r["success"]) for r in rows), sum(len(r["success"]) for r in rows)
    return f"{100 * rate:.2f} % ({wins} / {trials})"


def _paper_average(figures: list[float | None]) -> str:
    return NO_FIGURE if not figures or None in figures else _paper(sum(figures) / len(figures))


def _success_table(results: Mapping[str, dict], tasks: Sequence[str], core: str,
                   variants: Sequence[str], paper_of) -> list[str]:
    head = "| method | " + " | ".join(f"{task} | paper" for task in tasks) + " | average | paper |"
    lines = [head, "|---|" + "---:|---:|" * (len(tasks) + 1)]
    for variant in variants:
        row = [results.get(Cell(task, variant, core).name) for task in tasks]
        figures = [paper_of(task).get(variant) for task in tasks]
        cells = " | ".join(f"{_rate(r)} | {_paper(f)}" for r, f in zip(row, figures))
        lines.append(f"| {METHODS[variant]} | {cells} | {_average(row)} | {_paper_average(figures)} |")
    return lines


def _failure_table(results: Mapping[str, dict], cells: Sequence[Cell]) -> list[str]:
    lines = ["| cell | failures (stage reached, reason) |", "|---|---|"]
    for cell in cells:
        found = results.get(cell.name)
        lines.append(f"| {cell.name} | {NOT_RUN if found is None else failure_cells(found)} |")
    return lines


def table_i(results: Mapping[str, dict], tasks: Sequence[str], core: str) -> str:
    """Table I: success in the clean scene of every variant at ``core``, and the failures."""
    cells = [Cell(t, v, core) for v in TABLE_I_VARIANTS for t in tasks]
    return "\n".join([
        f"### Table I: success in the clean scene ({CORES[core]}; paper: real FR3, 12 trials each)",
        "", *_success_table(results, tasks, core, TABLE_I_VARIANTS, lambda t: TASKS[t].paper_table_i),
        "", *_failure_table(results, cells)])


def table_ii(results: Mapping[str, dict], tasks: Sequence[str], core: str, level: int) -> str:
    """Table II: ``results`` are the disturbed evaluations (at ``level``) of the Table I cells."""
    cells = [Cell(t, v, core) for v in TABLE_II_VARIANTS for t in tasks]
    return "\n".join([
        f"### Table II: success under visual disturbance level {level} ({CORES[core]}; the "
        "Table I checkpoints; paper: real FR3, 12 trials each)",
        "", *_success_table(results, tasks, core, TABLE_II_VARIANTS, lambda t: TASKS[t].paper_table_ii),
        "", *_failure_table(results, cells)])


def _paper_q4(task: str, variant: str, core: str) -> str:
    if core == "ddpm":
        return _paper(TASKS[task].paper_table_i.get(variant), " (Table I)")
    return _paper(TASKS[task].paper_q4.get(core, {}).get(variant))


def table_q4(results: Mapping[str, dict], tasks: Sequence[str]) -> str:
    """Q4: the generative cores with and without the trace-focused module, and the failures."""
    tasks = [t for t in Q4_TASKS if t in tasks]
    label = {"dp": "w/o TF (DP)", "tfdp": "w/ TF (TF-DP)"}
    lines = ["### Q4: generative cores in the clean scene (DDIM-10, flow matching 10 steps; "
             "paper: Task 3, drawers, 12 trials each)", "",
             "| task | policy | " + " | ".join(f"{CORES[k]} | paper" for k in KINDS) + " |",
             "|---|---|" + "---:|---:|" * len(KINDS)]
    for task in tasks:
        for variant in Q4_VARIANTS:
            cells = " | ".join(f"{_rate(results.get(Cell(task, variant, k).name))} | "
                               f"{_paper_q4(task, variant, k)}" for k in KINDS)
            lines.append(f"| {task} | {label[variant]} | {cells} |")
    cells = [Cell(t, v, k) for t in tasks for v in Q4_VARIANTS for k in KINDS]
    return "\n".join([*lines, "", *_failure_table(results, cells)])


def _convolutions(impl: str) -> str:
    """A setting's words for the UNet's convolutions: none for XLA's (the benches' rows from before
    they recorded it), ', convolutions as <impl>' otherwise."""
    return "" if impl == "xla" else f", convolutions as {impl}"


def read_benchmarks(folder: str) -> dict[str, list[dict]]:
    """The efficiency measurements in the benchmark JSON files of ``folder``:
    {'inference': [...], 'training_memory': [...]}, each item {'source': file name, 'setting':
    words, 'values': {variant: chunk ms | step MiB}, 'vs_dp': {variant: ratio - 1}}. infer_bench
    files ({'meta', 'rows'}) give chunk_ms per (sampler, dtype, image size), and where a row has
    it its ``vs_dp``, the median ratio of rounds timed alternately with dp's, which the table
    then quotes instead of the ratio of the medians; train_bench files ({'config', 'results'})
    give XLA's peak bytes of the compiled step (step_bytes) where they recorded it."""
    found: dict[str, list[dict]] = {"inference": [], "training_memory": []}
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        with open(path) as f:
            data = json.load(f)
        source = os.path.basename(path)
        if data.get("meta", {}).get("benchmark") == "infer_bench":
            groups: dict[str, dict] = {}
            paired: dict[str, dict] = {}
            for row in data["rows"]:
                cast = f", weights cast {row['weights_cast']}" if row.get("weights_cast") else ""
                unrolled = f", {row['unroll']} steps per loop iteration" if row.get("unroll", 1) != 1 else ""
                convs = _convolutions(row.get("conv_impl", "xla"))
                setting = (f"{data['meta']['device']}, {row['sampler']}, {row['dtype']}"
                           f"{cast}{unrolled}{convs}, {row['image_size']} px")
                groups.setdefault(setting, {})[row["variant"]] = row["chunk_ms"]
                if row.get("vs_dp") is not None:
                    paired.setdefault(setting, {})[row["variant"]] = row["vs_dp"]
            found["inference"] += [{"source": source, "setting": s, "values": v, "vs_dp": paired.get(s, {})}
                                   for s, v in groups.items()]
        elif "config" in data and "results" in data:
            config = data["config"]
            by_impl: dict[str, dict] = {}
            for row in data["results"]:
                if isinstance(row.get("step_bytes"), (int, float)):
                    per_variant = by_impl.setdefault(row.get("conv_impl", "xla"), {})
                    per_variant[row["variant"]] = row["step_bytes"] / 2**20
            for impl, values in by_impl.items():
                convs = _convolutions(impl)
                setting = (f"{data['device']}, {config['preset']} preset, batch {config['batch']}, "
                           f"{config['dtype']}{convs}, {config['image_size']} px")
                found["training_memory"].append({"source": source, "setting": setting, "values": values})
    return found


def _measured(values: dict, variant: str, unit: str, digits: int, vs_dp: Mapping[str, float]) -> str:
    if variant not in values:
        return NOT_MEASURED
    text = f"{values[variant]:,.{digits}f} {unit}"
    if variant in vs_dp:
        text += f" ({100 * vs_dp[variant]:+.1f} %, paired)"
    elif variant != "dp" and "dp" in values:
        text += f" ({100 * (values[variant] / values['dp'] - 1):+.1f} %)"
    return text


def _q3_part(title: str, rows: list[dict], paper: dict, unit: str, digits: int) -> list[str]:
    variants = TABLE_I_VARIANTS
    paper_cells = ["reference" if v == "dp" else
                   (f"+{paper[v]:g} %" if v in paper else NO_FIGURE) for v in variants]
    lines = [f"{title}:", "", "| measurement | " + " | ".join(METHODS[v] for v in variants) + " |",
             "|---|" + "---:|" * len(variants),
             f"| paper ({PAPER_Q3['device']}), vs DP | " + " | ".join(paper_cells) + " |"]
    for row in rows:
        lines.append(f"| ours: {row['setting']} ({row['source']}) | "
                     + " | ".join(_measured(row["values"], v, unit, digits, row.get("vs_dp", {}))
                                  for v in variants) + " |")
    if not rows:
        lines.append("| ours | " + " | ".join([NOT_MEASURED] * len(variants)) + " |")
    return lines


def table_q3(benchmarks: Mapping[str, list[dict]], folder: str) -> str:
    """Q3: our chunk latency and training memory per variant (``read_benchmarks`` of ``folder``)
    beside the paper's ratios to DP."""
    return "\n".join([
        f"### Q3: efficiency (benchmark JSON in {folder}; paper: TF-DP's field renders in "
        f"about {PAPER_Q3['field_rendering_ms']} ms)", "",
        *_q3_part("Inference, one action chunk at batch 1", benchmarks.get("inference", []),
                  PAPER_Q3["inference_vs_dp_pct"], "ms", 2), "",
        *_q3_part("Training memory, XLA's peak of one compiled train step",
                  benchmarks.get("training_memory", []), PAPER_Q3["training_memory_vs_dp_pct"], "MiB", 0)])


def _entry(results: dict | None, paper: float | None) -> dict:
    """One cell of tables.json: our figures (or 'not run') and the paper's (or None)."""
    if results is None:
        return {"ours": NOT_RUN, "paper_pct": paper}
    wins, trials = sum(results["success"]), len(results["success"])
    return {"ours": {"successes": wins, "trials": trials, "success_pct": 100 * wins / trials,
                     "failures": failure_counts(results),
                     "results": results.get("files", {}).get("results")},
            "paper_pct": paper}


def tables_record(tables: Sequence[str], clean: Mapping[str, dict], disturbed: Mapping[str, dict],
                  tasks: Sequence[str], core: str, level: int, benchmarks: Mapping[str, list]) -> dict:
    """What ``tables.json`` holds: per table, cell name -> ``_entry`` (Q3: the measurements)."""
    record: dict = {"tasks": list(tasks), "core": core, "disturbance": level}
    if "1" in tables:
        record["table_i"] = {Cell(t, v, core).name: _entry(clean.get(Cell(t, v, core).name),
                                                         TASKS[t].paper_table_i.get(v))
                             for t in tasks for v in TABLE_I_VARIANTS}
    if "2" in tables:
        record["table_ii"] = {Cell(t, v, core).name: _entry(disturbed.get(Cell(t, v, core).name),
                                                          TASKS[t].paper_table_ii.get(v))
                              for t in tasks for v in TABLE_II_VARIANTS}
    if "q4" in tables:
        q4 = {}
        for t in (t for t in Q4_TASKS if t in tasks):
            for v in Q4_VARIANTS:
                for k in KINDS:
                    paper = (TASKS[t].paper_table_i if k == "ddpm" else TASKS[t].paper_q4.get(k, {})).get(v)
                    q4[Cell(t, v, k).name] = _entry(clean.get(Cell(t, v, k).name), paper)
        record["q4"] = q4
    if "q3" in tables:
        record["q3"] = {"ours": dict(benchmarks), "paper": PAPER_Q3}
    return record


def tables_markdown(tables: Sequence[str], clean: Mapping[str, dict], disturbed: Mapping[str, dict],
                    tasks: Sequence[str], core: str, level: int, benchmarks: Mapping[str, list],
                    bench_dir: str) -> str:
    """The markdown of ``tables`` (in the order 1, 2, q4, q3), separated by blank lines."""
    parts = {"1": lambda: table_i(clean, tasks, core),
             "2": lambda: table_ii(disturbed, tasks, core, level),
             "q4": lambda: table_q4(clean, tasks),
             "q3": lambda: table_q3(benchmarks, bench_dir)}
    return "\n\n".join(parts[t]() for t in ("1", "2", "q4", "q3") if t in tables) + "\n"
