"""Experiments: the paper's reproduction, bench-maps and config files.

Its modules (docs/design.md maps them) hold the settings (:class:`ReproduceSettings`), the run
(:func:`run_reproduction`), its records, tables, figures and output files, bench-maps, config
and sweep files, policy evaluation, the changed-map study and the benchmarks' pieces.

Each name is loaded on first use, so ``from iql_torch.experiments import ReproduceSettings``
does not import torch.

Example:
    >>> from iql_torch.experiments import ReproduceSettings, plural, results_dict, run_reproduction
    >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
    >>> results_dict(rep)["format"], plural(rep.optimum["moves"], "move")
    ('iql_torch.reproduce/1', '1 move')
"""

from iql_torch.core.lazy import lazy_names

__getattr__, __dir__, __all__ = lazy_names(__name__, {
    "iql_torch.core.files": ("write_atomic",),
    "targets": ("check_out_dir", "check_out_file"),
    "bench_maps": ("format_bench", "resolve_bench_inputs", "run_bench", "scenario_warnings"),
    "bench_multi": ("expand_maps", "format_bench_maps", "run_bench_maps"),
    "curves": ("CURVE_COLUMNS", "curve_rows", "curves_csv_text", "tensorboard_writer_class", "write_curves_csv",
        "write_curves_tensorboard"),
    "configfile": ("MAX_CONFIG_BYTES", "ConfigError", "dump_toml", "load_config_file", "loads_toml", "normalise_keys",
        "read_config_bytes", "section_for", "write_toml"),
    "evaluate": ("POLICY_FORMAT", "evaluate_policy", "format_evaluation", "load_policy", "policy_map_size",
        "save_policy", "scenario_pool", "tabular_yardstick", "LENGTH_EDGES", "length_table", "success_by_length"),
    "figures": ("paths_figure", "plot_bench_paths", "plot_paths", "plot_policies", "plot_steps", "policy_figures",
        "steps_figure", "updated_cells"),
    "inputs": ("endpoints", "map_digest", "map_spec_for_scen", "optimum", "resolve_map"),
    "outputs": ("copy_config_file", "environment_info", "json_clean", "results_dict", "write_outputs"),
    "progress": ("ProgressBar",),
    "records": ("run_records", "summarise"),
    "run": ("Prepared", "Reproduction", "algo_configs", "finish", "prepare", "run_reproduction"),
    "sweep": ("RAY_ABSENT_NOTE", "RAY_MISSING", "SweepResult", "default_ray", "import_ray", "run_shard", "run_sweep"),
    "sweep_table": ("TABLE_COLUMNS_SWEEP", "check_shard_rows", "format_sweep_summary", "read_table",
        "summarise_sweep"),
    "sweep_spec": ("HYPER_KEYS", "ROW_SEED_STRIDE", "SHARD_FORMAT", "Shard", "SweepSpec", "load_sweep", "parse_sweep",
        "plan_shards", "shard_id"),
    "settings": ("BENCH_DEFAULTS", "DEFAULT_ALPHA", "LEARNER_OPTIONS", "MAIN_ALGOS", "PAPER_TABLE1", "RESULT_KEYS",
        "ReproduceSettings", "dataclass_defaults", "settings_record"),
    "tables": ("TABLE_COLUMNS", "csv_text", "format_table", "markdown_report", "plural", "table_rows"),
})
