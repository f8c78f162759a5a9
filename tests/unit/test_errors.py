"""voltswarm's errors cross process pools intact (`voltswarm margin` and `loop` run their work in pools: an error
that could not be unpickled there would hang the parent instead of reaching the user)."""

from __future__ import annotations

import pytest

from voltswarm.analysis import workers
from voltswarm.errors import CaseError, RunError, ScenarioError


def _raise(exc: Exception) -> None:
    raise exc


@pytest.mark.parametrize("exc", [ScenarioError("s.toml", "network.delay_s: must be ≥ 0"),
                                 CaseError("c.toml", ["bus[0].vn_kv: must be > 0", "line[2]: unknown bus"]),
                                 RunError("plant", "no steady operating point found")])
def test_an_error_raised_in_a_pool_worker_reaches_the_parent_as_it_was(exc: Exception):
    with pytest.raises(type(exc)) as got:
        workers.starmap(_raise, [(exc,)])
    assert str(got.value) == str(exc)


def test_a_command_that_needs_pandapower_says_how_to_install_it_when_it_is_missing(monkeypatch):
    import sys

    import pytest

    from voltswarm.errors import InputError, pandapower_module

    monkeypatch.setitem(sys.modules, "pandapower", None)  # as if not installed
    with pytest.raises(InputError, match=r"voltswarm validate: needs pandapower, an optional dependency: pip install "
                                         r"'voltswarm\[pandapower\]'") as err:
        pandapower_module("voltswarm validate")
    assert err.value.exit_code == 2
