"""Fleet work on Dask distributed: input order, failures named with their input, a killed
worker, and results equal to a sequential run bit for bit."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from irld_ros import cli
from irld_ros.core.errors import FleetError
from irld_ros.experiments import fleet
from irld_ros.experiments.calibration import CalibrationSettings, run_calibration
from irld_ros.experiments.fleet import fleet_map

ROOT = Path(__file__).resolve().parents[2]
BAGS = [ROOT / "bags" / f"{name}.mcap" for name in ("designed", "random", "unreachable")]


def square_or_fail(x: int) -> int:
    """x * x after a pause that varies with x (results arrive out of order); 3 raises."""
    time.sleep(0.05 * (x % 4))
    if x == 3:
        raise ValueError(f"task {x} refuses")
    return x * x


def slow_identity(task: tuple[int, str]) -> tuple[int, int]:
    """(x, the worker's pid) after 0.5 s; a file ``X-PID`` in the directory says it started."""
    x, started = task
    (Path(started) / f"{x}-{os.getpid()}").touch()
    time.sleep(0.5)
    return x, os.getpid()


def without_timing(value):
    """``value`` with every timing entry (``timing``, ``wall_time_s``, ``mean_wall_time_s``) dropped, recursively."""
    if isinstance(value, dict):
        return {k: without_timing(v) for k, v in value.items() if k not in ("timing", "wall_time_s", "mean_wall_time_s")}
    if isinstance(value, list):
        return [without_timing(v) for v in value]
    return value


@pytest.mark.parametrize("workers", [0, 2])
def test_results_come_in_input_order_and_a_failure_is_named_with_its_input(workers, capsys):
    run = fleet_map(square_or_fail, range(8), workers=workers, desc="squares", progress=False)
    assert run.results == [0, 1, 4, None, 16, 25, 36, 49]
    assert [(f.index, f.task, f.error) for f in run.failures] == [(3, 3, "ValueError: task 3 refuses")]
    assert "square_or_fail" in run.failures[0].traceback
    assert run.workers == workers and run.where == ("in-process" if workers == 0 else "local")
    assert "squares 3 failed: ValueError: task 3 refuses" in capsys.readouterr().err
    with pytest.raises(FleetError, match=r"1 of 8 tasks failed \(3: ValueError: task 3 refuses\)"):
        run.values()


@pytest.mark.slow
def test_a_killed_worker_loses_no_task_and_duplicates_none(tmp_path):
    from distributed import Client, LocalCluster

    killed: list[int] = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0", silence_logs=50) as cluster:
        with Client(cluster, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=60)
            victim = min(client.run(os.getpid).values())

        def kill_mid_task() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                mine = [f for f in tmp_path.iterdir() if f.name.endswith(f"-{victim}")]
                if len(mine) >= 2:  # past its first task: now in the middle of another
                    os.kill(victim, signal.SIGKILL)
                    killed.append(int(max(mine, key=lambda f: f.stat().st_mtime_ns).name.split("-")[0]))
                    return
                time.sleep(0.02)

        killer = threading.Thread(target=kill_mid_task)
        killer.start()
        run = fleet_map(slow_identity, [(x, str(tmp_path)) for x in range(20)], scheduler=cluster.scheduler_address, progress=False)
        killer.join()
    assert killed, "the worker was never killed"
    assert not run.failures
    assert [x for x, _ in run.results] == list(range(20))
    assert run.results[killed[0]][1] != victim  # the task it was running ran again elsewhere
    with pytest.raises(ProcessLookupError):
        os.kill(victim, 0)


def test_an_unreachable_scheduler_is_one_sentence(monkeypatch, capsys):
    monkeypatch.setattr(fleet, "CONNECT_TIMEOUT_S", 1.0)
    assert cli.main(["estimate", str(BAGS[0]), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("irld-ros estimate: error: cannot reach the Dask scheduler at 'tcp://127.0.0.1:9' within 1 s")
    assert err.count("\n") == 1


def test_several_bags_of_one_name_are_refused_before_any_work(tmp_path, capsys):
    other = tmp_path / "designed.mcap"
    other.write_bytes(BAGS[0].read_bytes())
    assert cli.main(["estimate", str(BAGS[0]), str(other), "--out", str(tmp_path / "out")]) == 2
    assert "would both write designed.json" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_one_bag_refuses_a_directory_as_its_out(tmp_path, capsys):
    assert cli.main(["estimate", str(BAGS[0]), "--method", "mle", "--out", str(tmp_path)]) == 2
    assert "it is a directory" in capsys.readouterr().err


@pytest.mark.slow
def test_several_bags_on_two_workers_equal_each_bag_estimated_alone_bit_for_bit(tmp_path, capsys):
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"not an mcap file")
    assert cli.main(["estimate", str(bad), *map(str, BAGS), "--workers", "2", "--out", str(tmp_path / "fleet")]) == 1
    captured = capsys.readouterr()
    assert "3 of 4 bags estimated on local (2 workers)" in captured.out and f"failed: {bad}" in captured.out
    assert f"estimate {bad} failed: BagError: " in captured.err
    assert sorted(p.name for p in (tmp_path / "fleet").iterdir()) == sorted(f"{bag.stem}.json" for bag in BAGS)
    for bag in BAGS:
        assert cli.main(["estimate", str(bag), "--out", str(tmp_path / f"{bag.stem}.json")]) == 0
        alone = json.loads((tmp_path / f"{bag.stem}.json").read_text())
        on_fleet = json.loads((tmp_path / "fleet" / f"{bag.stem}.json").read_text())
        assert without_timing(on_fleet) == without_timing(alone)
        assert on_fleet["estimate"]["theta"] == alone["estimate"]["theta"]


@pytest.mark.slow
def test_calibration_on_two_workers_equals_the_sequential_run_bit_for_bit():
    settings = CalibrationSettings(validation_seeds=2, test_seeds=1, variants=("ed",), demos=8, quick=True, inputs=("exact",))
    sequential = run_calibration(settings, progress=False, figures=False)
    on_fleet = run_calibration(settings, progress=False, figures=False, workers=2)
    assert without_timing(on_fleet) == without_timing(sequential)
    assert [r["seed"] for r in on_fleet["splits"]["validation"]["runs"]] == settings.splits()["validation"]
