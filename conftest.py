"""pytest set-up shared by tests/ and the doctests in iql_torch/.

* One thread: two OpenMP threads on two shared cores can stall badly.
* ``iql_torch/gym.py`` (the optional ``gymnasium`` extra) is left out of the doctests where
  gymnasium is not installed.
* Tests marked ``slow`` (long statistical or end-to-end checks, compile tests) are skipped
  in the default run, which stays a few minutes; ``--run-slow`` (or ``CI=true``, as CI
  sets it, or ``IQL_TORCH_SLOW=1``) runs them too.
"""

import importlib.util
import os

import pytest
import torch

torch.set_num_threads(1)

# iql_torch/gym.py needs the optional gymnasium extra: its doctests run only where it is installed
collect_ignore = [] if importlib.util.find_spec("gymnasium") else ["iql_torch/gym.py"]


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Every test starts on one torch thread: a command run in a test (the native backend's
    ``--threads`` default is every CPU) must not leave the next tests on two."""
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    yield
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run the tests marked slow (CI=true or IQL_TORCH_SLOW=1 do the same)")


def _run_slow(config) -> bool:
    if config.getoption("--run-slow"):
        return True
    return any(os.environ.get(k, "").lower() in ("1", "true", "yes") for k in ("CI", "IQL_TORCH_SLOW"))


def pytest_collection_modifyitems(config, items):
    if _run_slow(config):
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow (CI runs it)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
