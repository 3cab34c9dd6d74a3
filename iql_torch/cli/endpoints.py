"""Where a train or demo run is: the map and its start and goal (cells, scenario rows, or
points in metres), the robot options (a footprint on a map with a resolution: a ROS map
``.yaml``), and the paths written back in metres.

Example:
    >>> from iql_torch.cli import resolve_options
    >>> opts, _ = resolve_options("demo", {"map": "empty-8-8", "robot_radius": 0.3})
    >>> opts["robot_radius"], opts["plan_resolution"], opts["crop"]
    (0.3, None, False)
"""

from __future__ import annotations

from pathlib import Path

from iql_torch.experiments import ReproduceSettings, dataclass_defaults

from .values import Opt, bool_value, float_value, point_value

_REP = dataclass_defaults(ReproduceSettings)

__all__ = ["check_inputs", "robot_options", "train_endpoints", "scen_endpoints", "robot_endpoints", "demo_map",
           "world_paths"]


def robot_options() -> list[Opt]:
    """The options of a robot on a map in metres (a ROS map .yaml): endpoints in metres, its footprint.

    Example:
        >>> [o.flag for o in robot_options()]
        ['--start-xy', '--goal-xy', '--robot-radius', '--plan-resolution', '--crop']
    """
    return [
        Opt("--start-xy", point_value, None, "start point X,Y in metres in the map frame (a map with a resolution: "
            "a ROS map .yaml)", metavar="X,Y"),
        Opt("--goal-xy", point_value, None, "goal point X,Y in metres", metavar="X,Y"),
        Opt("--robot-radius", float_value(0.0, None, f32=False), 0.0, "inflate the obstacles by this radius in "
            "metres (the robot's footprint; 0: none)", metavar="M"),
        Opt("--plan-resolution", float_value(0.0, None, lo_open=True, f32=False), None, "plan on cells of this "
            "size in metres, a whole multiple of the map's (a coarse cell is blocked when any fine cell is; "
            "default: the map's)", metavar="M"),
        Opt("--crop", bool_value, False, "plan on the bounding box of the free cells (cuts a SLAM map's unknown "
            "border; cells keep their place in metres)", flag_only=True),
    ]


def check_inputs(opts: dict, need_one: bool = False) -> None:
    """The map and scenario options' errors, before a command loads torch: a ``--map`` that is neither a file
    nor a shipped map, a ``--scen`` that is neither a file nor a shipped scenario file, and (``need_one``)
    neither ``--map``, ``--scen`` nor ``--maps``.

    Example:
        >>> check_inputs({"map": "nope"})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileNotFoundError: map 'nope' is neither an existing file nor a shipped map (shipped: ...
        >>> check_inputs({"map": None, "scen": None}, need_one=True)
        Traceback (most recent call last):
        ...
        ValueError: give --scen FILE and/or --map MAP
    """
    from iql_torch.world import check_map_spec, resolve_scen

    if need_one and all(opts.get(k) is None for k in ("map", "scen", "maps")):
        raise ValueError("give --scen FILE and/or --map MAP")
    if opts.get("map") is not None:
        check_map_spec(opts["map"])
    if opts.get("scen") is not None:
        resolve_scen(opts["scen"])


def train_endpoints(opts: dict):
    """``(grid_map, source, start, goal, loaded)`` for train: --start/--goal, or --scen row --row, or the
    map's own .scen (then the robot options: :func:`robot_endpoints`); ``loaded`` is the map as loaded.

    Example:
        >>> from iql_torch.cli import resolve_options
        >>> opts, _ = resolve_options("train", {"map": "empty-8-8", "row": 1})
        >>> m, source, start, goal, loaded = train_endpoints(opts)
        >>> source, m is loaded, (start, goal) == scen_endpoints(opts)[2:4]
        ('shipped:empty-8-8', True, True)
    """
    loaded, source, start, goal, from_scen = scen_endpoints(opts)
    grid_map, start, goal = robot_endpoints(opts, loaded, start, goal, from_scen)
    return grid_map, source, start, goal, loaded


def scen_endpoints(opts: dict):
    """``(grid_map, source, start, goal, from_scen)``: the map and endpoints before the robot options, and
    whether the endpoints came from scenario rows.

    Example:
        >>> from iql_torch.cli import resolve_options
        >>> opts, _ = resolve_options("train", {"map": "empty-8-8", "start": (0, 0), "goal": (7, 7)})
        >>> scen_endpoints(opts)[1:]
        ('shipped:empty-8-8', (0, 0), (7, 7), False)
    """
    from iql_torch.experiments import map_spec_for_scen, plural, resolve_map
    from iql_torch.world import load_scenarios, resolve_scen

    map_spec = opts["map"]
    scen = None
    if opts["scen"] is not None:
        scen_path = resolve_scen(opts["scen"])
        if map_spec is None:
            map_spec = map_spec_for_scen(scen_path)
    if map_spec is None:
        map_spec = _REP["map"]
    grid_map, own_scen, source = resolve_map(map_spec)
    if opts["scen"] is not None:
        if opts["start"] is not None or opts["goal"] is not None:
            raise ValueError("give --scen/--row or --start/--goal, not both")
        scen = load_scenarios(scen_path, grid_map)
        if opts["row"] >= len(scen):
            raise ValueError(f"--row {opts['row']} is past the end of {opts['scen']} ({plural(len(scen), 'row')})")
        sc = scen[opts["row"]]
        return grid_map, source, sc.start, sc.goal, True
    given = [opts[k] for k in ("start", "goal", "start_xy", "goal_xy")]
    if all(v is None for v in given) and own_scen:
        if opts["row"] >= len(own_scen):
            raise ValueError(f"--row {opts['row']} is past the end of the map's scenarios "
                             f"({plural(len(own_scen), 'row')})")
        return grid_map, source, own_scen[opts["row"]].start, own_scen[opts["row"]].goal, True
    return grid_map, source, opts["start"], opts["goal"], False


def robot_endpoints(opts: dict, grid_map, start, goal, from_scen: bool = False):
    """``(grid_map, start, goal)``: the map after --robot-radius / --plan-resolution / --crop, and the cells of
    --start-xy / --goal-xy (``start``/``goal`` kept where not given in metres).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> m = GridMap(torch.zeros(2, 4, dtype=torch.bool), resolution=0.5)
        >>> opts = {"robot_radius": 0.0, "plan_resolution": 1.0, "crop": False, "start_xy": (0.1, 0.1), "goal_xy": None}
        >>> g, s, _ = robot_endpoints(opts, m, None, (1, 0))
        >>> (g.width, g.height, s)
        (2, 1, (0, 0))
    """
    from iql_torch.world import point_cell, robot_map

    if opts.get("robot_radius") or opts.get("plan_resolution") is not None or opts.get("crop"):
        if from_scen:
            raise ValueError("the scenario rows are cells of the map as loaded; with --robot-radius, "
                             "--plan-resolution or --crop give --start-xy/--goal-xy (or --start/--goal)")
        grid_map = robot_map(grid_map, radius=opts["robot_radius"], resolution=opts["plan_resolution"],
                             crop=opts["crop"])
    for k in ("start", "goal"):
        if opts.get(f"{k}_xy") is not None:
            cell = point_cell(grid_map, opts[f"{k}_xy"], k)
            start, goal = (cell, goal) if k == "start" else (start, cell)
    return grid_map, start, goal


def demo_map(opts: dict) -> dict:
    """demo's ``map``, ``start`` and ``goal`` settings under the robot options (``{}`` without any).

    Example:
        >>> demo_map({k: None for k in ("start_xy", "goal_xy", "robot_radius", "plan_resolution", "crop")})
        {}
    """
    if not any(opts[k] for k in ("start_xy", "goal_xy", "robot_radius", "plan_resolution", "crop")):
        return {}
    from iql_torch.experiments import resolve_map

    grid_map, scen, _ = resolve_map(opts["map"])
    start, goal = opts["start"], opts["goal"]
    from_scen = bool(scen) and all(opts[k] is None for k in ("start", "goal", "start_xy", "goal_xy"))
    grid_map, start, goal = robot_endpoints(opts, grid_map, start, goal, from_scen)
    return {"map": grid_map, "start": start, "goal": goal}


def world_paths(rep, opts: dict, out: Path, loaded) -> list:
    """A map in metres: the optimal and the learned path (the first seed's) as map-frame points, in
    OUT/paths.csv, paths.json, path_<name>.yaml (nav_msgs/Path) and paths.png; prints their lengths;
    returns the files written.

    Example:
        >>> import tempfile, pathlib
        >>> from iql_torch.cli import main
        >>> from iql_torch.world import GridMap
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / "m.pgm").write_bytes(b"P2 3 1 255 254 254 254")
        >>> _ = (d / "m.yaml").write_text("image: m.pgm\\nresolution: 0.5\\norigin: [0, 0, 0]\\nnegate: 0\\n"
        ...                               "occupied_thresh: 0.65\\nfree_thresh: 0.196\\n")
        >>> main(["train", "--map", str(d / "m.yaml"), "--start-xy", "0.1,0.2", "--goal-xy", "1.4,0.3",
        ...       "--episodes", "50", "--seeds", "1", "--out", str(d / "out"), "--quiet"])  # doctest: +ELLIPSIS
        m: iql, start (0, 0), goal (2, 0), optimum 2.000 (2 moves); 1 seed in one batch on ...
        in metres (3x1 cells of 0.5 m): start (0.1, 0.2), goal (1.4, 0.3); optimal 1.30 m, learned 1.30 m
        ...
        0
    """
    import math

    from iql_torch.viz import save_figure, world_path_figure
    from iql_torch.world import save_paths, world_path

    m = rep.grid_map
    ends = {"start_xy": opts.get("start_xy"), "goal_xy": opts.get("goal_xy")}
    paths = {"optimal": world_path(m, rep.optimum["path"], **ends)}
    if rep.runs[0]["greedy_reached"]:
        paths["learned"] = world_path(m, rep.runs[0]["greedy_path"], **ends)
    lengths = ", ".join(f"{k} {sum(math.dist(a, b) for a, b in zip(v, v[1:])):.2f} m" for k, v in paths.items())
    print(f"in metres ({m.width}x{m.height} cells of {m.resolution:g} m): start {paths['optimal'][0]}, "
          f"goal {paths['optimal'][-1]}; {lengths}")
    files = [save_paths(out / "paths.csv", paths), save_paths(out / "paths.json", paths)]
    files += [save_paths(out / f"path_{k}.yaml", v) for k, v in paths.items()]
    fig = world_path_figure(m, paths, background=loaded if loaded is not m else None)
    return files + [save_figure(fig, out / "paths.png")]
