"""The default thread count: the cores other processes leave free, never more than the process may use."""

import os

import pytest

from fgr2r import perf
from fgr2r.perf import THREAD_CAP, busy_cores, choose_threads, default_threads, usable_cores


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
    lines = []
    assert choose_threads(lines.append, busy=1.7) == 1
    assert lines == ["warning: the machine is busy (other processes use 1.7 cores of 2): threads=1, as more "
                     "threads than free cores slow every update; threads=N sets it"]
    lines.clear()
    assert choose_threads(lines.append, busy=0.2) == 2 and lines == []


def test_without_proc_stat_the_load_average_stands_in(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(perf, "busy_cores", lambda: None)
    monkeypatch.setattr(os, "getloadavg", lambda: (1.7, 1.0, 0.5))
    lines = []
    assert choose_threads(lines.append) == 1 and "load average 1.70 of 2" in lines[0]


def _stat(path, rows):
    path.write_text("cpu  0 0 0 0 0 0 0 0 0 0\n" + "".join(
        f"cpu{k} {u} 0 {s} {i} 0 0 0 0 0 0\n" for k, (u, s, i) in enumerate(rows)))


def test_busy_cores_counts_the_ticks_of_the_process_s_cpus_only(tmp_path, monkeypatch):
    """Two CPUs of three are ours: over the window cpu0 was fully busy, cpu1 idle (cpu2, busy, is
    another process's business), and this process used no CPU -> one busy core."""
    stat = tmp_path / "stat"
    _stat(stat, [(100, 0, 100), (0, 0, 200), (0, 0, 0)])
    times = iter([(1.0, 0.0), (1.0, 0.0)])
    monkeypatch.setattr(os, "times", lambda: next(times))
    monkeypatch.setattr("time.sleep", lambda s: _stat(stat, [(150, 50, 100), (0, 0, 300), (100, 0, 0)]))
    assert busy_cores(cpus={0, 1}, stat=str(stat)) == pytest.approx(1.0)


def test_busy_cores_leaves_out_this_process_s_own_work(tmp_path, monkeypatch):
    """The same window, with all of cpu0's 100 ticks this process's own (1 s at 100 ticks/s):
    nothing else is running, as right after an install or during the command's data generation."""
    stat = tmp_path / "stat"
    _stat(stat, [(100, 0, 100), (0, 0, 200)])
    times = iter([(1.0, 0.0), (1.0 + 100 / os.sysconf("SC_CLK_TCK"), 0.0)])
    monkeypatch.setattr(os, "times", lambda: next(times))
    monkeypatch.setattr("time.sleep", lambda s: _stat(stat, [(200, 0, 100), (0, 0, 300)]))
    assert busy_cores(cpus={0, 1}, stat=str(stat)) == pytest.approx(0.0)


def test_busy_cores_is_none_without_proc_stat(tmp_path):
    assert busy_cores(cpus={0}, stat=str(tmp_path / "missing")) is None
