"""Benchmarks at any scale: Dask and Ray executors, dead workers, the journal, --resume, sweep.

Every run here is compared with the same problems run in this process (``--workers 1``): the
rows must be identical but for the planning times (wall clock).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from apf3d import cli
from apf3d.tools import bench, executors, journal

pytestmark = pytest.mark.slow  # real Dask and Ray clusters, killed workers

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_panda.json"
TIMES = ("planning_time_s",)


def strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows without their wall-clock fields."""
    return [{k: v for k, v in r.items() if k not in TIMES} for r in rows]


@pytest.fixture(scope="module")
def problems(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two copies of the 6 golden Panda problems (12 problems, two files)."""
    root = tmp_path_factory.mktemp("scale")
    out = []
    for name in ("a.json", "b.json"):
        shutil.copy(GOLDEN, root / name)
        out.append(root / name)
    return out


@pytest.fixture(scope="module")
def serial(problems: list[Path]) -> list[dict[str, Any]]:
    return bench.run_benchmark(bench.list_tasks(problems))


def killer(pool_kind: str, at: int = 2) -> tuple[Any, dict[int, int], list[int]]:
    """A progress callback that kill -9s one worker once ``at`` results are in."""
    workers: dict[int, int] = {}
    killed: list[int] = []

    def progress(done: int, total: int) -> None:
        if done >= at and not killed and workers:
            pid = sorted(workers)[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    return progress, workers, killed


# --------------------------------------------------------------------- the executors
@pytest.mark.parametrize("kind", ["process", "dask", "ray"])
def test_a_cluster_gives_the_results_of_one_process(kind: str, problems: list[Path],
                                                    serial: list[dict[str, Any]]) -> None:
    """A process pool, a real dask LocalCluster (2 workers) and a local Ray runtime: rows
    identical to --workers 1, each worker loading the robot once (not once per problem)."""
    if kind != "process":
        pytest.importorskip(executors.NEEDS[kind][0],
                            reason=f"--executor {kind} needs pip install 'apf3d[{kind}]'")
    workers: dict[int, int] = {}
    with executors.open_pool(executors.PoolSpec(kind, 2)) as pool:
        rows = bench.run_benchmark(bench.list_tasks(problems), pool, workers=workers)
    assert strip(rows) == strip(serial)
    # each worker loads the robot at most once (none if forked with it already cached)
    assert 1 <= len(workers) <= 2 and set(workers.values()) <= {0, 1}
    if kind != "process":  # spawned workers start empty
        assert set(workers.values()) == {1}


@pytest.mark.parametrize("kind", ["process", "dask", "ray"])
def test_kill_a_worker_in_the_middle_of_a_run(kind: str, problems: list[Path],
                                              serial: list[dict[str, Any]]) -> None:
    """kill -9 of a worker after 2 results: its problem is retried, nothing is lost, and the
    rows are still those of one process."""
    if kind != "process":
        pytest.importorskip(executors.NEEDS[kind][0],
                            reason=f"--executor {kind} needs pip install 'apf3d[{kind}]'")
    progress, workers, killed = killer(kind)
    with executors.open_pool(executors.PoolSpec(kind, 2)) as pool:
        rows = bench.run_benchmark(bench.list_tasks(problems), pool, progress, None, workers)
    assert len(killed) == 1
    assert strip(rows) == strip(serial)
    if kind == "process":  # the broken pool was replaced: new workers ran the rest
        assert len(workers) >= 3
    assert all(r["status"] != "CRASH" for r in rows)


def _die_on(item: int) -> int:
    """A task whose item 3 kills its worker process every time."""
    if item == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return item * item


def _die_once(item: tuple[int, str]) -> int:
    """Item 3 kills its worker the first time only (a marker file remembers)."""
    value, marker = item
    if value == 3 and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return value * value


def test_a_problem_that_kills_its_worker_twice_is_a_crash_not_a_hang() -> None:
    with executors.open_pool(executors.PoolSpec("process", 2)) as pool:
        out = dict(executors.stream(_die_on, list(range(8)), pool,
                                    lambda item, error: f"crash {item}: {error}"))
    assert out.pop(3) == "crash 3: its worker process died twice"
    assert out == {i: i * i for i in range(8) if i != 3}  # the others ran, once each


def test_a_problem_that_kills_its_worker_once_is_retried(tmp_path: Path) -> None:
    items = [(i, str(tmp_path / "marker")) for i in range(8)]
    with executors.open_pool(executors.PoolSpec("process", 2)) as pool:
        out = dict(executors.stream(_die_once, items, pool, lambda item, error: None))
    assert (tmp_path / "marker").exists()  # the worker did die
    assert out == {i: i * i for i in range(8)}


def test_a_worker_that_dies_idle_breaks_no_task() -> None:
    """The pool can break between two results (an idle worker killed): a submit that finds it
    broken is not a task failure; the pool is replaced and every task runs once."""

    with executors.open_pool(executors.PoolSpec("process", 2)) as pool:
        old = pool.executor
        assert isinstance(old, cf.ProcessPoolExecutor)
        assert old.submit(abs, -1).result() == 1  # the workers exist
        os.kill(next(iter(old._processes)), signal.SIGKILL)
        deadline = time.monotonic() + 30
        while not getattr(old, "_broken", False) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert getattr(old, "_broken", False), "the pool never noticed its dead worker"
        out = dict(executors.stream(abs, list(range(-6, 0)), pool,
                                    lambda item, error: f"crash {item}"))
        assert pool.executor is not old  # replaced
    assert out == {i: 6 - i for i in range(6)}


def test_crash_rows_count_in_the_summary() -> None:
    row = bench.crash_row(bench.Task("/x/set.json", 4, "apf"), "its worker process died twice")
    assert row["status"] == "CRASH" and row["success"] is False and row["name"] == "set[4]"
    summary = bench.summarize([row])["all"]
    assert summary["crashes"] == 1 and summary["solved"] == 0 and summary["invalid"] == 0


def test_worker_lost_knows_the_executors_errors() -> None:
    from concurrent.futures.process import BrokenProcessPool

    assert executors.worker_lost(BrokenProcessPool("x"))
    assert not executors.worker_lost(ValueError("x"))
    killed = type("KilledWorker", (Exception,), {})
    assert executors.worker_lost(killed("x"))


def test_pool_spec_checks_its_arguments() -> None:
    from apf3d.exceptions import InvalidParameter

    with pytest.raises(InvalidParameter, match="--executor must be one of process, dask, ray"):
        executors.PoolSpec("spark", 2)
    with pytest.raises(InvalidParameter, match="--workers must be >= 1, got 0"):
        executors.PoolSpec("process", 0)
    with pytest.raises(InvalidParameter, match="--address needs --executor dask or ray"):
        executors.PoolSpec("process", 2, "tcp://h:8786")


@pytest.mark.parametrize(("kind", "install"), [("dask", "apf3d[dask]"), ("ray", "apf3d[ray]")])
def test_a_missing_cluster_package_says_what_to_install(
        kind: str, install: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, executors.NEEDS[kind][0], None)  # import fails
    code = cli.main(["bench", str(GOLDEN), "--executor", kind, "--address", "local"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"--executor {kind} needs" in err and f"pip install '{install}'" in err


# --------------------------------------------------------------------- journal and resume
def bench_json(path: Path) -> list[dict[str, Any]]:
    return strip(json.loads(path.read_text())["problems"])


def test_resume_after_the_journal_is_cut(problems: list[Path], serial: list[dict[str, Any]],
                                         tmp_path: Path) -> None:
    """Run, keep the first 5 journal lines and half of the 6th (a kill mid-write), --resume:
    the same BENCH.json as the uninterrupted run, and only the missing problems ran."""
    out = tmp_path / "BENCH.json"
    args = ["bench", *map(str, problems), "--out", str(out)]
    assert cli.main(args) == 0
    full = json.loads(out.read_text())
    lines = journal.journal_path(out).read_text().splitlines(keepends=True)
    assert len(lines) == 12 and strip(full["problems"]) == strip(serial)
    journal.journal_path(out).write_text("".join(lines[:5]) + lines[5][:40])
    out.unlink()
    assert cli.main([*args, "--resume"]) == 0
    resumed = json.loads(out.read_text())
    assert strip(resumed["problems"]) == strip(full["problems"])
    assert resumed["problems"][:5] == full["problems"][:5]  # the journal's rows, as they were
    again = journal.journal_path(out).read_text().splitlines()
    assert again[:5] == [line.rstrip("\n") for line in lines[:5]] and len(again) == 12


def test_journal_keys_and_a_corrupt_line(tmp_path: Path) -> None:
    from apf3d.exceptions import InvalidParameter

    k1 = journal.task_key("a.json", 0, "apf", {"max_step": 0.02})
    assert k1 == journal.task_key(str(Path("a.json").resolve()), 0, "apf", {"max_step": 0.02})
    assert k1 != journal.task_key("a.json", 0, "apf", {"max_step": 0.03})
    assert k1 != journal.task_key("a.json", 0, "hybrid", {"max_step": 0.02})
    assert k1 != journal.task_key("a.json", 1, "apf", {"max_step": 0.02})
    path = tmp_path / "B.jsonl"
    with journal.Journal(path) as j:
        j.append(k1, {"status": "REACHED"})
    assert journal.read_journal(path) == {k1: {"status": "REACHED"}}
    path.write_text("garbage\n" + path.read_text())
    with pytest.raises(InvalidParameter, match=r"B\.jsonl:1: not a journal line"):
        journal.read_journal(path)


def test_resume_needs_out(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", str(GOLDEN), "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err


def _bench_process(files: list[Path], out: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "apf3d.cli", "bench", *map(str, files),
                             "--out", str(out), *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_for_lines(path: Path, n: int, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and path.read_text().count("\n") >= n:
            return
        time.sleep(0.05)
    err = proc.stderr.read().decode() if proc.stderr and proc.poll() is not None else ""
    raise AssertionError(f"{path} never got {n} lines (exit {proc.poll()}): {err}")


@pytest.fixture()
def four_files(problems: list[Path], tmp_path: Path) -> list[Path]:
    """24 problems: enough that a run is still going when it is killed."""
    out = []
    for i in range(4):
        shutil.copy(GOLDEN, tmp_path / f"set{i}.json")
        out.append(tmp_path / f"set{i}.json")
    return out


def test_kill_the_bench_process_then_resume(four_files: list[Path],
                                            serial: list[dict[str, Any]],
                                            tmp_path: Path) -> None:
    """kill -9 of ``apf3d bench --workers 2`` itself after 3 results: its workers exit too,
    and --resume completes the run with the rows of an uninterrupted one."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "BENCH.json"
    proc = _bench_process(four_files, out, "--workers", "2")
    _wait_for_lines(journal.journal_path(out), 3, proc)
    children = psutil.Process(proc.pid).children()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _, alive = psutil.wait_procs(children, timeout=20)
    assert children and not alive  # no orphan workers
    done = journal.journal_path(out).read_text().count("\n")
    assert not out.exists() and 3 <= done < 24
    assert cli.main(["bench", *map(str, four_files), "--out", str(out), "--resume"]) == 0
    assert bench_json(out) == strip(serial[:6]) * 4


def test_kill_a_pool_worker_of_the_bench_command(four_files: list[Path],
                                                 serial: list[dict[str, Any]],
                                                 tmp_path: Path) -> None:
    """kill -9 of one worker of ``apf3d bench --workers 2``: the run completes, identical."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "BENCH.json"
    proc = _bench_process(four_files, out, "--workers", "2")
    _wait_for_lines(journal.journal_path(out), 2, proc)
    children = psutil.Process(proc.pid).children()
    assert children, "no worker process to kill"
    os.kill(children[0].pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    rows = bench_json(out)
    assert [r["status"] for r in rows] == [r["status"] for r in serial[:6]] * 4, err.decode()
    assert rows == strip(serial[:6]) * 4


# --------------------------------------------------------------------- sweep
def test_sweep_writes_its_table(problems: list[Path], tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "SWEEP.json"
    code = cli.main(["sweep", str(problems[0]), "--planner", "apf", "--limit", "2",
                     "--grid", "influence_distance=0.05,0.1", "--grid", "max_step=0.03",
                     "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    table = (tmp_path / "SWEEP.txt").read_text()
    assert table.strip() in text
    lines = table.splitlines()
    assert lines[0].split()[:4] == ["setting", "solved", "solved", "%"]
    assert [line.split()[:2] for line in lines[2:]] == [
        ["influence_distance=0.05", "max_step=0.03"], ["influence_distance=0.1", "max_step=0.03"]]
    report = json.loads(out.read_text())
    assert [s["options"] for s in report["settings"]] == [
        {"influence_distance": 0.05, "max_step": 0.03},
        {"influence_distance": 0.1, "max_step": 0.03}]
    assert all(len(s["problems"]) == 2 for s in report["settings"])
    assert journal.journal_path(out).read_text().count("\n") == 4
    if _has("matplotlib"):
        assert (tmp_path / "SWEEP.png").stat().st_size > 0 and "plot:" in text
    else:
        assert "pip install 'apf3d[plot]'" in text


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def test_sweep_checks_its_grid(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = str(tmp_path / "S.json")
    assert cli.main(["sweep", str(GOLDEN), "--grid", "max_step", "--out", out]) == 2
    assert "--grid expects OPTION=V1,V2,..., got 'max_step'" in capsys.readouterr().err
    assert cli.main(["sweep", str(GOLDEN), "--grid", "max_stp=1,2", "--out", out]) == 2
    assert "unknown planner option 'max_stp'" in capsys.readouterr().err
    assert cli.main(["sweep", str(GOLDEN), "--out", out]) == 2
    assert "at least one --grid" in capsys.readouterr().err


def test_grid_values_are_json_or_strings() -> None:
    from apf3d.tools import sweep

    grid = sweep.parse_grid(["max_step=0.02, 0.03", "control_points=nearest,paper"])
    assert grid == {"max_step": [0.02, 0.03], "control_points": ["nearest", "paper"]}
    assert [sweep.label(s) for s in sweep.settings(grid)] == [
        "max_step=0.02 control_points=nearest", "max_step=0.02 control_points=paper",
        "max_step=0.03 control_points=nearest", "max_step=0.03 control_points=paper"]
