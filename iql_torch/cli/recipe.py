"""``train-neural --recipe NAME``: named presets of train-neural's flags, in stages (:data:`RECIPES`).

``planner`` is the map-conditioned planner of docs/neural.md, "Train it with a curriculum of map
sizes": a VIN-Bellman net trained by neural IQL on fresh 8x8 maps (``OUT/stage-8x8``), then on
16x16 maps from that net, gently (``OUT``: the final ``checkpoint.pt``). Flags given beside
``--recipe`` (or in a config file) replace the preset's value in every stage (``--seed``,
``--frames``, ``--pool``...), except ``--init-from``: the first stage's start (the later stages
start from the stage before).

Example:
    >>> [name for name, _ in RECIPES["planner"]]
    ['stage-8x8', '']
    >>> recipe_flags("planner")[1][:4]
    ['--pool', 'random:16x16:0.2', '--vin-k', '32']
"""

from __future__ import annotations

import shlex

__all__ = ["RECIPES", "recipe_flags", "recipe_stages"]

_PLANNER = ("--net vin --vin-init shifts --vin-boundary frame --vin-terminal goal --vin-kernel fixed --vin-discount 0.99"
            " --algo iql --envs 16 --frames-per-batch 64 --updates-per-batch 16 --target-update 100 --n-eval 200")

#: recipe -> its stages: (the stage's folder inside OUT, "" for OUT itself; the stage's flags)
RECIPES = {
    "planner": (
        ("stage-8x8", "--pool random:8x8:0.2 --vin-k 16 --max-steps 64 --frames 32768 --eval-every 8192 " + _PLANNER),
        ("", "--pool random:16x16:0.2 --vin-k 32 --max-steps 128 --frames 4096 --eval-every 1024 --lr 2e-4 "
             "--eps-start 0.5 " + _PLANNER),
    ),
}


def recipe_flags(name: str) -> list[list[str]]:
    """Each stage's preset flags, as on a command line (``--init-from`` of a later stage not included).

    Example:
        >>> recipe_flags("planner")[0][-2:]
        ['--n-eval', '200']
    """
    if name not in RECIPES:
        raise ValueError(f"--recipe: unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return [shlex.split(flags) for _, flags in RECIPES[name]]


def recipe_stages(name: str, opts: dict, given, options) -> list[tuple[str, dict]]:
    """``(folder, options)`` of each stage of recipe ``name`` (the folder: a path inside ``opts["out"]``, or it).

    ``opts``: train-neural's resolved options; ``given``: the keys given as flags or in a config file
    (they keep their value in every stage); ``options``: train-neural's :class:`~iql_torch.cli.Opt` list
    (the preset's flags are converted by them). A later stage starts from the one before
    (``init_from``: its ``checkpoint.pt``).

    Example:
        >>> from iql_torch.cli import OPTIONS
        >>> opts = {o.dest: o.default for o in OPTIONS["train-neural"]}
        >>> stages = recipe_stages("planner", {**opts, "out": "runs/p", "seed": 3}, {"seed"}, OPTIONS["train-neural"])
        >>> [(d, o["pool"], o["vin_k"], o["seed"], o["init_from"]) for d, o in stages]
        [('runs/p/stage-8x8', 'random:8x8:0.2', 16, 3, None), ('runs/p', 'random:16x16:0.2', 32, 3, 'runs/p/stage-8x8/checkpoint.pt')]
    """
    by_flag = {o.flag: o for o in options}
    out, before, stages = str(opts["out"]), None, []
    for (folder, _), flags in zip(RECIPES[name], recipe_flags(name)):
        stage = dict(opts, recipe=None)
        for i in range(0, len(flags), 2):
            o = by_flag[flags[i]]
            if o.dest not in given:
                stage[o.dest] = o.conv(flags[i + 1])
        where = f"{out}/{folder}" if folder else out
        stage["out"] = where
        if before is not None:
            stage["init_from"] = f"{before}/checkpoint.pt"
        stages.append((where, stage))
        before = where
    return stages
