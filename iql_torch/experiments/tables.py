"""The reproduction's tables and the text around them.

* :func:`table_rows` / :data:`TABLE_COLUMNS` / :func:`csv_text` -- ``table1.csv`` and ``ablations.csv``;
* :func:`format_table` -- the summary as a Markdown or plain-text table (``paper``: with
  the paper's Table I beside it); :func:`markdown_report` -- the whole ``table1.md``;
* :func:`plural` -- ``"1 move"``, ``"2 moves"``.

Example:
    >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
    >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
    >>> print(format_table(rep, rep.summary, markdown=False).splitlines()[0][:28])
    Algorithm  Final path, moves
"""

from __future__ import annotations

import csv
import io
from typing import Sequence

from .run import Reproduction
from .settings import PAPER_TABLE1

__all__ = ["TABLE_COLUMNS", "table_rows", "format_table", "markdown_report", "csv_text", "plural"]


def _fmt(mean, std=None, digits=2) -> str:
    if mean is None:
        return "–"
    s = f"{mean:.{digits}f}"
    if std is not None:
        s += f" ± {std:.{digits}f}"
    return s


def plural(n: int, noun: str) -> str:
    """``n`` and ``noun``, with an ``s`` unless ``n`` is 1 (for the reports' counts).

    Example:
        >>> plural(1, "move"), plural(2, "move"), plural(0, "seed")
        ('1 move', '2 moves', '0 seeds')
    """
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


#: the columns of ``table1.csv`` / ``ablations.csv``; ``time_per_run_basis`` says what
#: ``time_per_run_s`` is: ``algorithm`` (its own sub-batches' time / its runs) or ``batch``
#: (the whole batch's time / all runs, amortized)
TABLE_COLUMNS = [
    "algo", "runs", "greedy_success", "greedy_optimal", "final_moves_mean", "final_moves_std", "final_octile_mean",
    "final_octile_std", "repeated_moves_mean", "repeated_moves_std", "repeated_octile_mean", "repeated_octile_std",
    "optimum_moves", "optimum_octile", "converged", "converged_episode_mean", "converged_episode_std",
    "episodes_mean", "env_steps_mean", "time_per_run_s", "time_per_run_basis", "batch_wall_s",
]


def table_rows(rep: Reproduction, summary: Sequence[dict]) -> list[dict]:
    """Rows of ``table1.csv`` / ``ablations.csv`` (:data:`TABLE_COLUMNS`).

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> row = table_rows(rep, rep.summary)[2]
        >>> row["algo"], row["runs"], row["optimum_moves"], row["time_per_run_basis"]
        ('iql', 2, 1, 'batch')
    """
    rows = []
    for s in summary:
        r = {k: s.get(k) for k in TABLE_COLUMNS}
        r["optimum_moves"] = rep.optimum["moves"]
        r["optimum_octile"] = rep.optimum["octile"]
        r["time_per_run_s"], r["time_per_run_basis"] = rep.time_per_run(s["algo"])
        r["batch_wall_s"] = rep.timing["batch_wall_s"]
        rows.append(r)
    return rows


def format_table(rep: Reproduction, summary: Sequence[dict], *, markdown: bool = True, paper: bool = False) -> str:
    """The summary as a Markdown (or plain) table; ``paper`` adds the paper's Table I columns.

    *Time / run* is the algorithm's own time per run where it was measured (its runs had
    sub-batches of their own), else the batch time / all runs, marked ``(amortized)``.

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> format_table(rep, rep.summary, markdown=False).splitlines()[0].split("  ")[:3]
        ['Algorithm', 'Final path, moves', 'Final path, octile']
        >>> format_table(rep, rep.summary).splitlines()[2].split(" | ")[:3]  # one of the 2 rollouts reached the goal
        ['| iql', '1.00', '1.00']
    """
    n = rep.settings.seeds
    head = ["Algorithm", "Final path, moves", "Final path, octile", "Repeated path at conv., octile",
            "Optimal runs", "Episodes at convergence", "Converged", "Greedy success", "Time / run"]
    if paper:
        head += ["Paper: path", "Paper: episodes", "Paper: time"]
    rows = []
    for s in summary:
        row = [
            s["algo"], _fmt(s["final_moves_mean"], s["final_moves_std"]), _fmt(s["final_octile_mean"], s["final_octile_std"]),
            _fmt(s["repeated_octile_mean"], s["repeated_octile_std"]), f"{s['greedy_optimal']}/{n}",
            _fmt(s["converged_episode_mean"], s["converged_episode_std"], 0), f"{s['converged']}/{n}",
            f"{s['greedy_success']}/{n}", _time_cell(*rep.time_per_run(s["algo"])),
        ]
        if paper:
            p = PAPER_TABLE1.get(s["algo"])
            row += ([f"{p['final_path']}", "failed" if p["episodes"] is None else f"{p['episodes']}", f"{p['time_s']:g} s"]
                    if p else ["", "", ""])
        rows.append(row)
    if not markdown:
        widths = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
        fmt = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
        return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _time_cell(seconds: float, basis: str) -> str:
    return f"{seconds * 1000:.1f} ms" + (" (amortized)" if basis == "batch" else "")


def _timing_note(rep: Reproduction, summary) -> str:
    """Which way the batch was trained, and what *Time / run* therefore is."""
    t, b, s = rep.timing, len(rep.runs), rep.settings
    k = t["sub_batches"]
    how = (f"one batched run of all {b} runs" if k == 1 else
           f"{k} sub-batches run one after another (`--chunks {k}`; the numbers do not depend on the split)")
    bases = {rep.time_per_run(r["algo"])[1] for r in summary}
    if bases == {"algorithm"}:
        what = ("*Time / run* is each algorithm's own training time / its runs (its runs were trained together, "
                "so this too is shared out over them).")
    elif bases == {"batch"}:
        what = f"*Time / run* is amortized: the batch time / the {b} runs, the same for every algorithm."
    else:
        what = ("*Time / run* is each algorithm's own training time / its runs where its runs had sub-batches of "
                f"their own, else (marked *amortized*) the batch time / the {b} runs.")
    return f"- Training took {t['batch_wall_s']:.2f} s on `{rep.result.backend}` ({s.device}) as {how}. {what}"


def markdown_report(rep: Reproduction, summary: Sequence[dict], title: str, paper: bool = False) -> str:
    """The Markdown document of ``table1.md`` / ``ablations.md``: the setting, the table and its notes.

    ``paper`` adds the paper's Table I columns (:func:`format_table`).

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> doc = markdown_report(rep, rep.summary, "Table I (reproduction)")
        >>> doc.splitlines()[0], "| iql |" in doc
        ('# Table I (reproduction)', True)
    """
    s, o = rep.settings, rep.optimum
    m = rep.grid_map
    lines = [
        f"# {title}", "",
        f"Map `{m.name}` ({m.width}x{m.height}, {100 * m.blocked_fraction:.1f}% blocked), start {tuple(rep.start)}, "
        f"goal {tuple(rep.goal)}; exact optimum (planner, octile, no corner cutting): **{o['octile']:.3f}** "
        f"({plural(o['moves'], 'move')}).",
        f"{plural(s.seeds, 'run')} per algorithm (seeds {s.seed}..{s.seed + s.seeds - 1}, paired across algorithms), "
        f"up to {plural(s.episodes, 'episode')}, stop rule: the same successful path {plural(s.repeat, 'time')} "
        "in a row; "
        f"alpha {s.alpha}, gamma {s.gamma}, Q0 {s.q_init}, reward `{s.reward}`.",
        "",
        format_table(rep, summary, paper=paper),
        "",
        "- *Final path*: the greedy rollout of the final Q-table, mean ± sample std over the runs whose rollout "
        "reached the goal (*Greedy success*). *Optimal runs*: rollouts whose octile length equals the optimum.",
        "- *Repeated path at conv.*: the path repeated when the stop rule fired (converged runs only); it can differ "
        "from the final greedy path because learning continues during the repeats.",
        "- *Episodes at convergence*: mean ± std over converged runs; *Converged*: runs whose stop rule fired "
        f"within {plural(s.episodes, 'episode')}.",
        _timing_note(rep, summary),
    ]
    if paper:
        lines.append("- *Paper* columns: the paper's Table I (its own map, Python 3.6, one run at a time); its "
                     "path length unit is not stated.")
    return "\n".join(lines) + "\n"


def csv_text(rows: Sequence[dict]) -> str:
    """The text of ``table1.csv`` / ``ablations.csv`` for :func:`table_rows` output.

    Floats are written with 6 significant digits, None as an empty cell.

    Example:
        >>> print(csv_text([{"algo": "iql", "runs": 2, "final_moves_mean": 3.0000001}]).splitlines()[1][:18])
        iql,2,,,3,,,,,,,,,
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)) for k, v in r.items()})
    return buf.getvalue()
