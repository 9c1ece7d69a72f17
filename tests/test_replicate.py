"""experiments.replicate: the Table-I markdown, and continuing an interrupted replicate."""

import json

from experiments import replicate, train


def results_of(variant, outcomes):
    """A results.json dict with one episode per (success, stage, reason, event) outcome."""
    episodes = []
    for seed, (success, stage, reason, event) in enumerate(outcomes):
        failure = None if success else {"reason": reason, "stage": stage}
        if event is not None:
            failure["event"] = event
        episodes.append({"seed": seed, "success": success, "stage": stage, "events": [],
                         "steps": 10, "failure": failure})
    success = [e["success"] for e in episodes]
    return {"task": "keyboard", "variant": variant, "sampler": "ddpm", "sampler_steps": 100,
            "seeds": list(range(len(episodes))), "success": success,
            "success_rate": sum(success) / len(success), "episodes": episodes}


def test_the_table_counts_successes_and_groups_failures_by_stage():
    rows = {"dp": results_of("dp", [(False, 3, "wrong event", "delete"), (True, 5, None, None),
                                    (False, 3, "wrong event", "delete"), (False, 0, "time limit", None)]),
            "tfdp": results_of("tfdp", [(True, 5, None, None)] * 4)}
    lines = replicate.table("keyboard", rows).splitlines()
    assert lines[2] == ("| dp | 25.00 % | 1 / 4 | 8.33 % | "
                        "stage 0 time limit x1; stage 3 wrong event (delete) x2 |")
    assert lines[3] == "| tfdp | 100.00 % | 4 / 4 | 100.00 % | none |"


def test_finished_variants_are_reused_not_retrained(tmp_path, monkeypatch):
    for variant in ("dp", "tfdp"):
        (tmp_path / variant).mkdir()
        with open(tmp_path / variant / "results.json", "w") as f:
            json.dump(results_of(variant, [(variant == "tfdp", 2, "time limit", None)] * 3), f)

    def no_training(args):
        raise AssertionError(f"{args.variant} was trained again")

    monkeypatch.setattr(train, "run", no_training)
    assert replicate.main(["--variants", "dp,tfdp", "--eval-seeds", "3", "--out", str(tmp_path)]) == 0
    assert "| tfdp | 100.00 % | 3 / 3 |" in (tmp_path / "table.md").read_text()
    with open(tmp_path / "replicate.json") as f:
        assert set(json.load(f)["variants"]) == {"dp", "tfdp"}


def test_results_of_other_seeds_are_not_reused(tmp_path):
    with open(tmp_path / "results.json", "w") as f:
        json.dump(results_of("dp", [(True, 5, None, None)] * 3), f)
    assert replicate.finished_results(str(tmp_path), [0, 1, 2]) is not None
    assert replicate.finished_results(str(tmp_path), list(range(24))) is None
    assert replicate.finished_results(str(tmp_path / "missing"), [0]) is None


def test_unknown_variants_are_rejected(capsys):
    assert replicate.main(["--variants", "dp,tfpd"]) == 2
    assert "tfpd" in capsys.readouterr().err
