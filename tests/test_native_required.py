"""Native parity can never vanish silently.

tests/test_native.py skips where the native extension does not build (no C++ compiler).
CI sets ``IQL_TORCH_REQUIRE_NATIVE=1``: there a failed build is a failure, with its reason.
"""

import os

import pytest

from iql_torch.train import native


@pytest.mark.skipif(os.environ.get("IQL_TORCH_REQUIRE_NATIVE", "") in ("", "0"),
                    reason="IQL_TORCH_REQUIRE_NATIVE is not set")
def test_the_native_extension_builds_where_it_is_required():
    assert native.available(), f"the native trainer did not build: {native.load_error()!r}"
