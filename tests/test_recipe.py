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
