"""Experiments: the paper's reproduction (settings, run, records, tables, figures), bench-maps
and config files."""

from .bench_maps import format_bench, resolve_bench_inputs, run_bench
from .configfile import ConfigError, dump_toml, load_config_file, loads_toml, normalise_keys, section_for, write_toml
from .reproduce import (
    DEFAULT_ALPHA, MAIN_ALGOS, PAPER_TABLE1, TABLE_COLUMNS, Prepared, ProgressBar, ReproduceSettings, Reproduction,
    algo_configs, endpoints, environment_info, finish, format_table, map_digest, map_spec_for_scen, optimum, plot_paths,
    plot_steps, prepare, resolve_map, resolve_scen, results_dict, run_records, run_reproduction, summarise, table_rows,
    write_outputs,
)
