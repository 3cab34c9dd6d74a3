"""benchmarks/neural.py holds updates per frame equal across drivers and B; neural_evidence.py's
table and figure say what the records hold."""

import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import neural  # noqa: E402
import neural_evidence  # noqa: E402


@pytest.mark.parametrize("batch", neural.BATCHES)
def test_updates_per_frame_are_the_same_at_every_batch(batch):
    s = neural.settings(batch, 10_000)
    assert s.frames_per_batch % s.num_envs == 0
    assert s.updates_per_batch / s.frames_per_batch == 1 / neural.FRAMES_PER_UPDATE
    rec = neural.record("x", batch, [1.0, 3.0, 2.0], [4.0, 5.0, 6.0], 6400, [200, 200, 200])
    assert rec["frames_per_s"] == 2.0 and rec["seconds"] == 5.0
    assert rec["updates_per_frame"] == 200 / 6400 == 1 / neural.FRAMES_PER_UPDATE


def _runs():
    curve = lambda *s: [[i * 10, v, None] for i, v in enumerate(s)]  # noqa: E731
    return [
        {"variant": "DQN", "seed": 0, "curve": curve(0.0, 0.2, 0.4), "random_success": 0.1, "final_success": 0.4,
         "frames": 20, "wall_s": 10.0, "cpu_s": 5.0},
        {"variant": "DQN", "seed": 1, "curve": curve(0.0, 0.4, 0.8), "random_success": 0.1, "final_success": 0.8,
         "frames": 20, "wall_s": 20.0, "cpu_s": 7.0},
        {"variant": "EBU", "seed": 0, "curve": curve(0.1, 0.5, 0.9), "random_success": 0.3, "final_success": 0.9,
         "frames": 20, "wall_s": 30.0, "cpu_s": 9.0},
    ]


def test_summary_is_mean_and_sample_std_over_seeds():
    rows = {r["variant"]: r for r in neural_evidence.summary(_runs())}
    assert set(rows) == {"DQN", "EBU"}  # variants without runs are left out
    dqn = rows["DQN"]
    assert dqn["mean"] == pytest.approx(0.6) and dqn["std"] == pytest.approx(math.sqrt(0.08))  # (0.4, 0.8)
    assert (dqn["seeds"], dqn["random"], dqn["wall_s"], dqn["cpu_s"]) == (2, 0.1, 15.0, 6.0)
    assert rows["EBU"]["std"] == 0.0 and rows["EBU"]["mean"] == 0.9


def test_figure_has_one_panel_per_variant_with_seeds_mean_and_baseline(tmp_path):
    pytest.importorskip("matplotlib")
    fig = neural_evidence.figure(_runs(), tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == ["DQN", "EBU"]
    dqn = axes[0]
    assert len(dqn.lines) == 2 + 1 + 1  # two seeds, the mean, the random baseline
    mean = [ln for ln in dqn.lines if ln.get_label().startswith("mean")][0]
    assert list(mean.get_ydata()) == pytest.approx([0.0, 0.3, 0.6])
    assert "success" in axes[0].get_ylabel() and axes[0].get_xlabel() == "env frames"
