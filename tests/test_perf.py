"""The default thread count: the cores other processes leave free, never more than the process may use."""

import os

from fgr2r.perf import THREAD_CAP, choose_threads, default_threads, usable_cores


def test_an_idle_machine_gets_every_usable_core_up_to_the_cap():
    assert default_threads(cores=2, load=0.0) == 2
    assert default_threads(cores=4, load=0.3) == 4
    assert default_threads(cores=64, load=0.0) == THREAD_CAP


def test_a_busy_machine_gets_the_free_cores_and_never_fewer_than_one():
    assert default_threads(cores=2, load=1.0) == 1  # one other busy process on two cores
    assert default_threads(cores=2, load=0.6) == 1  # 1.4 free cores round to 1
    assert default_threads(cores=16, load=5.2) == 8  # 10.8 free, capped
    assert default_threads(cores=16, load=11.0) == 5
    assert default_threads(cores=2, load=7.0) == 1


def test_the_usable_cores_are_the_process_s_affinity_shared_among_local_processes():
    mine = len(os.sched_getaffinity(0))
    assert usable_cores() == mine
    assert usable_cores(local_processes=2) == max(1, mine // 2)


def test_a_busy_machine_is_said_in_one_warning_line(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(os, "getloadavg", lambda: (1.7, 1.0, 0.5))
    lines = []
    assert choose_threads(lines.append) == 1
    assert lines == ["warning: the machine is busy (load average 1.70 on 2 cores): threads=1, as more threads "
                     "than free cores slow every update; threads=N sets it"]
    monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.1, 0.1))
    lines.clear()
    assert choose_threads(lines.append) == 2 and lines == []
