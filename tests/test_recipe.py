"""train-neural --recipe planner: docs/neural.md's two-stage curriculum as one command."""

import json
import re
import shlex
from pathlib import Path

import pytest
import torch

from iql_torch.cli import OPTIONS, main, resolve_options
from iql_torch.cli.recipe import recipe_flags, recipe_stages

torch.set_num_threads(1)
DOCS = Path(__file__).resolve().parents[1] / "docs" / "neural.md"


def _documented_stages() -> list[dict]:
    """The flags of docs/neural.md's two curriculum commands (COMMON expanded), as {flag: value}."""
    text = DOCS.read_text()
    block = text[text.index('COMMON="--net vin'):]
    block = block[:block.index("```")]
    common = " ".join(re.findall(r'COMMON="(?:\$COMMON )?([^"]*)"', block))
    runs = [c.replace("\\\n", " ") for c in re.split(r"\n(?=\.venv/bin/iql-torch)", block) if "train-neural" in c]
    out = []
    for run in runs:
        words = shlex.split(run.replace("$COMMON", common))[2:]
        flags, i = {}, 0
        while i < len(words):
            if i + 1 < len(words) and not words[i + 1].startswith("--"):
                flags[words[i]], i = words[i + 1], i + 2
            else:
                flags[words[i]], i = None, i + 1
        out.append(flags)
    return out


def test_the_preset_is_the_documented_curriculum():
    docs = _documented_stages()
    assert len(docs) == 2
    for documented, preset in zip(docs, recipe_flags("planner")):
        for run_only in ("--out", "--init-from", "--quiet"):
            documented.pop(run_only, None)
        assert dict(zip(preset[::2], preset[1::2])) == documented


def test_given_flags_keep_their_value_in_every_stage_and_stage_two_starts_from_stage_one():
    opts, _ = resolve_options("train-neural", {"recipe": "planner", "seed": 4, "frames": 64, "out": "r"})
    stages = recipe_stages("planner", opts, opts.pop("given"), OPTIONS["train-neural"])
    (d1, s1), (d2, s2) = stages
    assert (d1, d2) == ("r/stage-8x8", "r") and (s1["out"], s2["out"]) == (d1, d2)
    assert s1["seed"] == s2["seed"] == 4 and s1["frames"] == s2["frames"] == 64
    assert (s1["pool"], s1["vin_k"], s1["max_steps"], s1["lr"]) == ("random:8x8:0.2", 16, 64, opts["lr"])
    assert (s2["pool"], s2["vin_k"], s2["max_steps"], s2["lr"], s2["eps_start"]) == \
        ("random:16x16:0.2", 32, 128, 2e-4, 0.5)
    assert s1["init_from"] is None and s2["init_from"] == "r/stage-8x8/checkpoint.pt"
    assert s1["vin_discount"] == s2["vin_discount"] == 0.99 and s1["recipe"] is None


def test_recipe_refuses_resume(tmp_path, capsys):
    assert main(["train-neural", "--recipe", "planner", "--resume", "--out", str(tmp_path / "r")]) == 2
    assert "--resume continues one run" in capsys.readouterr().err
    assert main(["train-neural", "--recipe", "nope"]) == 2


@pytest.mark.slow
def test_a_tiny_planner_recipe_runs_both_stages(tmp_path, capsys):
    out = tmp_path / "p"
    tiny = ["--frames", "64", "--eval-every", "64", "--envs", "4", "--frames-per-batch", "16", "--n-eval", "4",
            "--updates-per-batch", "1", "--batch-size", "8", "--vin-hidden", "4"]
    assert main(["train-neural", "--recipe", "planner", *tiny, "--seed", "3", "--quiet", "--out", str(out)]) == 0
    one = json.loads((out / "stage-8x8" / "results.json").read_text())["settings"]
    two = json.loads((out / "results.json").read_text())["settings"]
    assert (out / "stage-8x8" / "checkpoint.pt").exists() and (out / "checkpoint.pt").exists()
    assert two["io"]["init_from"] == str(out / "stage-8x8" / "checkpoint.pt") and one["io"]["init_from"] is None
    assert one["seed"] == two["seed"] == 3
    text = json.dumps([one, two])
    assert "random:8x8:0.2" in json.dumps(one) and "random:16x16:0.2" in json.dumps(two), text


@pytest.mark.parametrize("net", ["gppn", "dilated"])
def test_a_recipe_with_another_net_trains_that_net_in_every_stage(net):
    from iql_torch.rl import NeuralSettings

    opts, _ = resolve_options("train-neural", {"recipe": "planner", "net": net, "out": "r"})
    stages = recipe_stages("planner", opts, opts.pop("given"), OPTIONS["train-neural"])
    for (where, stage), size, steps in zip(stages, (8, 16), (64, 128)):
        s = NeuralSettings.from_options({k: v for k, v in stage.items()
                                         if k not in ("out", "resume", "tensorboard", "threads", "quiet", "recipe")})
        assert (s.net.kind, s.task.spec, s.collection.max_steps) == (net, f"random:{size}x{size}:0.2", steps)
        assert not hasattr(s.net, "init")  # the preset's --vin-* flags do not reach another net
    assert stages[1][1]["init_from"] == "r/stage-8x8/checkpoint.pt"


def test_a_later_stage_past_the_work_limit_is_refused_before_any_training(tmp_path, capsys, monkeypatch):
    from iql_torch.cli import neural

    runs = []
    monkeypatch.setattr(neural, "_train_neural_run", lambda stage: runs.append(stage["out"]) or 0)
    # gppn at the preset's size: stage 1 (8x8) fits the default work limit, stage 2's evaluations (16x16) do not
    assert main(["train-neural", "--recipe", "planner", "--net", "gppn", "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("iql-torch: error: --recipe planner, stage 2 (random:16x16:0.2): "
                                               "--eval-max-steps: 6 evaluations x 200 episodes"), err
    assert runs == [] and not (tmp_path / "g").exists()
    assert main(["train-neural", "--recipe", "planner", "--net", "gppn", "--n-eval", "50", "--quiet",
                 "--out", str(tmp_path / "g")]) == 0
    assert runs == [str(tmp_path / "g" / "stage-8x8"), str(tmp_path / "g")]
    # OUT holds another run's checkpoint: the last stage would refuse it, so nothing trains
    runs.clear()
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "checkpoint.pt").write_bytes(b"")
    assert main(["train-neural", "--recipe", "planner", "--out", str(tmp_path / "g")]) == 2
    assert f"stage 2 (random:16x16:0.2): checkpoint {tmp_path / 'g' / 'checkpoint.pt'} exists" in capsys.readouterr().err
    assert runs == []
