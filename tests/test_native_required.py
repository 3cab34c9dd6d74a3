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


def test_a_first_build_says_so_on_stderr_and_a_cached_one_is_silent(tmp_path, monkeypatch, capsys):
    """The one-time compile (about half a minute) is announced; loading the cached library is not."""
    monkeypatch.setattr(native, "build_dir", lambda: tmp_path)
    monkeypatch.setattr(native, "_state", {"loaded": False, "error": None})
    monkeypatch.delenv("IQL_TORCH_QUIET_BUILD", raising=False)
    built = []

    def fake_build(d):
        built.append(d)
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(native, "_build", fake_build)
    native._load()
    err = capsys.readouterr().err
    assert built == [tmp_path] and "compiling the native trainer (once" in err and str(tmp_path) in err
    assert isinstance(native._state["error"], RuntimeError)
    # a library already in the cache folder is loaded without a word
    (tmp_path / native._LIB).write_bytes(b"")
    monkeypatch.setattr(native, "_state", {"loaded": False, "error": None})
    monkeypatch.setattr(native.torch.ops, "load_library", lambda path: None)
    native._load()
    assert capsys.readouterr().err == "" and len(built) == 1
