"""Real-time scheduling: the option's values, who gets which priority, and what happens where it is not allowed."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from voltswarm.errors import InputError
from voltswarm.runtime import rtsched

LINUX = hasattr(os, "sched_setscheduler")


@pytest.mark.parametrize("value", ["0", "99", "-3", "high", ""])
def test_a_bad_value_names_the_option(value: str) -> None:
    with pytest.raises(InputError) as e:
        rtsched.parse(value)
    assert "--rt-priority" in str(e.value) and "1–98" in str(e.value)


@pytest.mark.parametrize("priority", [0, 100])
def test_a_component_priority_out_of_range_names_the_option_and_the_range(priority: int) -> None:
    with pytest.raises(InputError) as e:
        rtsched.check(priority)
    assert "--rt-priority" in str(e.value) and "1–99" in str(e.value)


def test_values() -> None:
    assert rtsched.parse("auto") == "auto" and rtsched.parse("off") == "off" and rtsched.parse("7") == 7


def test_the_plant_server_is_one_above_the_rest() -> None:
    s = rtsched.Scheduling(20)
    assert (s.priority("plant"), s.priority("topology"), s.priority("agent-3")) == (21, 20, 20)
    assert s.priority("launcher") == 20  # never starved by its components
    assert s.describe() == "SCHED_FIFO 20 (the plant server 21)"
    normal = rtsched.resolve("off")[0]
    assert normal.priority("plant") is None and normal.describe().startswith("normal")


@pytest.mark.skipif(not LINUX, reason="SCHED_FIFO is Linux's")
def test_probing_leaves_the_caller_as_it_was() -> None:
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    rtsched.refusal(rtsched.DEFAULT + 1)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def _forbid(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)


def test_auto_where_it_is_not_permitted_runs_normal_and_says_how_to_allow_it(monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid(monkeypatch)
    scheduling, note = rtsched.resolve("auto")
    assert scheduling.base is None and "not permitted" in scheduling.describe()
    assert note is not None and "CAP_SYS_NICE" in note and "ulimit -r 21" in note


def test_a_number_that_is_not_permitted_is_bad_input(monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid(monkeypatch)
    with pytest.raises(InputError) as e:
        rtsched.resolve(30)
    assert "--rt-priority" in str(e.value) and "31" in str(e.value) and "Operation not permitted" in str(e.value)


def test_auto_is_normal_priority_in_lockstep() -> None:
    scheduling, note = rtsched.resolve("auto", realtime=False)
    assert scheduling.base is None and note is None and "lockstep" in scheduling.describe()


@pytest.mark.skipif(not LINUX or rtsched.refusal(21) is not None, reason="this user may not use SCHED_FIFO")
def test_lifted_comes_back_to_the_old_policy() -> None:
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with rtsched.lifted(20):
        assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == (os.SCHED_FIFO, 20)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


@pytest.mark.skipif(not LINUX or rtsched.refusal(21) is not None, reason="this user may not use SCHED_FIFO")
def test_a_process_restarted_during_the_run_loads_at_the_normal_policy() -> None:
    """The launcher starts a component's next process inside children_at_normal: the child begins at the normal
    policy (its imports must not hold a core from the running swarm), and the launcher stays at its own priority,
    inside the block and after it."""
    probe = [sys.executable, "-c", "import os; print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)"]
    with rtsched.lifted(20):
        with rtsched.children_at_normal():
            assert (os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(0).sched_priority) == (
                os.SCHED_FIFO, 20)
            normal = subprocess.run(probe, capture_output=True, text=True, check=True).stdout.split()
        assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == (os.SCHED_FIFO, 20)
        same = subprocess.run(probe, capture_output=True, text=True, check=True).stdout.split()
    assert normal == [str(os.SCHED_OTHER), "0"] and same == [str(os.SCHED_FIFO), "20"]
