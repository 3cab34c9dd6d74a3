"""The package's rooms and the rule of which may import which.

``core < world < learn < train < viz < rl < gym < experiments < cli``: a module imports only its
own room and the rooms below it (``gym`` is one module, the optional Gymnasium door over ``rl``).
Across rooms it goes through the room's package (its public names), except ``core``, whose
submodules are its API. No import cycles, counting the
imports inside functions too. The core, world, learn and train rooms import torch (and
numpy) alone: TorchRL stays in ``rl``; the modules that declare settings and choices
(:data:`TORCH_FREE`) and the command line's import no torch, and the room packages load
their names on first use. Sizes: at most ~400 lines of code a module and ~80 a
function (docstrings, comments and blank lines not counted); split by concept.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "iql_torch"
ROOMS = ["core", "world", "learn", "train", "viz", "rl", "gym", "experiments", "cli"]
RANK = {r: i for i, r in enumerate(ROOMS)}
MAX_CODE_LINES = 400  # per module: lines of code, docstrings, comments and blank lines not counted
MAX_FUNCTION_LINES = 80  # per function, counted alike
# functions still over MAX_FUNCTION_LINES, each with the most code lines it may have: they may only shrink
LONG_FUNCTIONS = {
    "iql_torch.world.problem.build": 139, "iql_torch.experiments.evaluate.evaluate_policy": 106,
    "iql_torch.world.solver._solve": 97,
    "iql_torch.experiments.bench_maps.run_bench": 119,
    "iql_torch.experiments.sweep.run_sweep": 87, "iql_torch.experiments.plain_loop.run_plain": 85,
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """Every iql_torch module ``name`` imports (anywhere in the file), with its line."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    mods = _modules()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.startswith("iql_torch")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("iql_torch"):
                continue
            found.append((mod, node.lineno))
            for a in node.names:  # `from pkg import submodule`
                if f"{mod}.{a.name}" in mods:
                    found.append((f"{mod}.{a.name}", node.lineno))
    return found


def _room(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_every_module_is_in_a_room():
    loose = [m for m in _modules() if m != "iql_torch" and _room(m) is None and m != "iql_torch._envs"]
    assert loose == [], f"modules outside the rooms {ROOMS}: {loose}"


def test_rooms_import_only_rooms_below_them_through_their_packages():
    bad = []
    for name, path in _modules().items():
        me = _room(name)
        if me is None:
            continue
        for mod, line in _imports(name, path):
            other = _room(mod)
            where = f"{path.relative_to(PKG.parent)}:{line}"
            if mod == "iql_torch":
                bad.append(f"{where}: imports the top-level package")
            elif other is None:
                continue
            elif RANK[other] > RANK[me]:
                bad.append(f"{where}: {me} imports {mod} (a higher room)")
            elif other != me and other != "core" and mod != f"iql_torch.{other}":
                bad.append(f"{where}: imports {mod}; across rooms use iql_torch.{other}")
            elif other == me and mod == f"iql_torch.{me}" and not path.name == "__init__.py":
                bad.append(f"{where}: imports its own room's package; import the sibling module")
    assert bad == [], "\n".join(bad)


def test_no_import_cycles_lazy_ones_included():
    mods = _modules()
    graph = {n: sorted({m for m, _ in _imports(n, p) if m in mods and m != n}) for n, p in mods.items()}
    # a package imports its submodules; a submodule's import of a sibling resolves through the package
    # only for the names it asks for, so edges go module -> module as written.
    state, stack, cycles = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in graph[n]:
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n)
    assert cycles == [], "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def code_lines(source: str) -> tuple[set[int], dict[str, int]]:
    """(the line numbers of code in ``source``, {function name: its code lines}): docstrings,
    comments and blank lines are not code.

    Example:
        >>> lines, funcs = code_lines("def f():\\n    # c\\n\\n    return 1\\n")
        >>> sorted(lines), funcs
        ([1, 4], {'f': 2})
    """
    tree = ast.parse(source)
    text = source.splitlines()
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                docs.update(range(first.lineno, first.end_lineno + 1))
    code = {i for i, ln in enumerate(text, 1) if ln.strip() and not ln.strip().startswith("#") and i not in docs}
    funcs = {}
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = len(code & set(range(node.lineno, node.end_lineno + 1)))
            funcs[node.name] = max(n, funcs.get(node.name, 0))
    return code, funcs


@pytest.mark.parametrize("name", sorted(_modules()))
def test_no_module_over_400_code_lines_and_no_long_function(name):
    code, funcs = code_lines(_modules()[name].read_text(encoding="utf-8"))
    assert len(code) <= MAX_CODE_LINES, f"{name} has {len(code)} lines of code (split it by concept: at most ~{MAX_CODE_LINES})"
    for f, n in funcs.items():
        most = LONG_FUNCTIONS.get(f"{name}.{f}", MAX_FUNCTION_LINES)
        assert n <= most, f"{name}.{f} has {n} lines of code (at most {most}: split it)"


def test_the_size_rules_count_code_not_docstrings():
    src = '"""' + "doc\n" * 600 + '"""\n' + "x = 1\n" * 3 + "def f():\n" + "    y = 2\n" * 90
    code, funcs = code_lines(src)
    assert len(code) == 3 + 1 + 90 and funcs == {"f": 91}
    assert all(n > MAX_FUNCTION_LINES for n in LONG_FUNCTIONS.values())  # an entry that shrank below goes


def test_torch_only_rooms_do_not_import_torchrl_or_tensordict():
    code = (
        "import sys\n"
        "import iql_torch.core.rng, iql_torch.core.grid, iql_torch.core.explore, iql_torch.core.td\n"
        "import iql_torch.core.backtrack, iql_torch.core.tracking\n"
        "import iql_torch.world, iql_torch.learn, iql_torch.train, iql_torch.train.native, iql_torch.viz\n"
        "for room in (iql_torch.world, iql_torch.learn, iql_torch.train, iql_torch.viz):\n"
        "    [getattr(room, name) for name in room.__all__]  # every name, loaded on first use\n"
        "from iql_torch import TorchLoop, GridProblem, load_shipped\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torchrl', 'tensordict'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"torch-only modules pulled in: {out.stdout.strip()}"


#: the modules that declare settings, defaults and choices: the command line builds its options from them
TORCH_FREE = ["iql_torch.core.choices", "iql_torch.core.lazy", "iql_torch.core.schema", "iql_torch.core.numeric",
              "iql_torch.core.files", "iql_torch.world.pool_spec", "iql_torch.world.shipped", "iql_torch.learn.algos",
              "iql_torch.train.settings",
              "iql_torch.train.neural_parts", "iql_torch.train.neural_settings", "iql_torch.viz.defaults",
              "iql_torch.experiments.settings", "iql_torch.experiments.configfile", "iql_torch.cli.options",
              "iql_torch.cli.commands", "iql_torch.cli.main"]


def test_the_settings_modules_and_the_command_line_import_no_torch():
    code = (
        "import importlib, sys\n"
        f"for name in {TORCH_FREE!r}:\n"
        "    importlib.import_module(name)\n"
        "from iql_torch.learn import ALGOS, AlgoConfig\n"
        "from iql_torch.train import BACKENDS, NeuralSettings, TrainSettings\n"
        "from iql_torch.experiments import ReproduceSettings\n"
        "ReproduceSettings(), NeuralSettings(), ALGOS['iql'].replace(alpha=0.5)\n"
        "print(','.join(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'numpy', 'torchrl', 'ray'})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"torch-free modules pulled in: {out.stdout.strip()}"


def test_the_shell_does_use_torchrl():
    code = "import sys, iql_torch.rl; print('torchrl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
