"""The update worker without DDS: coalescing (one thread, no overlap), supersede, failures, close.

The fits here are controllable stand-ins (they block on an event, then return a marker
estimate), so every test waits on the worker's own conditions, never on time.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from irld_ros.core.config import EstimatorConfig
from irld_ros.core.demos import Transitions
from irld_ros.core.errors import IRLDError
from irld_ros.core.estimators import Estimate
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node.worker import CurrentEstimate, UpdateJob, UpdateResult, UpdateWorker, failure_message, fit_job

TIMEOUT = 10.0
TILE_MAP = designed_map()


def _estimate(tag: float) -> Estimate:
    K = 2
    return Estimate(
        method="mle",
        tile_names=("land", "pit"),
        theta=np.full((K, 5, 5), tag),
        probs=np.full((K, 5, 5), 0.2),
        prob_std=np.full((K, 5, 5), np.nan),
        information_share=np.ones(K),
        identifiable=np.ones(K, dtype=bool),
        reward=np.zeros(49),
        Q=np.zeros((49, 5)),
        V=np.zeros(49),
        pi=np.full((49, 5), 0.2),
        log_likelihood={"total": -1.0},
        iterations=1,
        converged=True,
        wall_time_s=0.0,
    )


class Owner:
    """A stand-in node: a lock, a data counter the jobs copy, the results it received."""

    def __init__(self, fit=None) -> None:
        self.lock = threading.RLock()
        self.n_data = 0
        self.results: list[UpdateResult] = []
        self.gate = threading.Event()
        self.fits: list[UpdateJob] = []
        self.worker = UpdateWorker(self.prepare, self.results.append, lock=self.lock, fit=fit or self.blocking_fit)
        self.worker.start()

    def prepare(self) -> UpdateJob | None:
        if self.n_data == 0:
            return None
        z = np.zeros(self.n_data, dtype=np.int64)
        return UpdateJob(
            generation=self.worker.generation,
            tile_map=TILE_MAP,
            config=EstimatorConfig(method="mle"),
            data=Transitions(z, z, z, z),
            last_seq=self.n_data - 1,
            stamp_ns=self.n_data,
            n_transitions=self.n_data,
        )

    def blocking_fit(self, job: UpdateJob) -> Estimate:
        self.fits.append(job)
        assert self.gate.wait(TIMEOUT), "the test never released the fit"
        return _estimate(job.n_transitions)


@pytest.fixture
def owner():
    o = Owner()
    yield o
    o.gate.set()
    assert o.worker.close(timeout=TIMEOUT)


def test_requests_during_an_update_coalesce_into_one_more_on_the_newest_data(owner):
    owner.n_data = 3
    owner.worker.request()
    assert owner.worker.wait_running(TIMEOUT)
    for n in (4, 5, 6):  # three requests while the first update runs
        owner.n_data = n
        owner.worker.request()
    assert owner.worker.requested and len(owner.fits) == 1, "no second fit while one runs"
    owner.gate.set()
    assert owner.worker.wait_finished(2, TIMEOUT)
    assert owner.worker.wait_idle(TIMEOUT)
    assert [r.job.n_transitions for r in owner.results] == [3, 6]
    assert [j.n_transitions for j in owner.fits] == [3, 6]
    assert owner.worker.started == owner.worker.finished == 2
    assert all(r.estimate is not None and not r.superseded and r.latency_s >= 0 for r in owner.results)


def test_supersede_discards_the_running_update(owner):
    owner.n_data = 5
    owner.worker.request()
    assert owner.worker.wait_running(TIMEOUT)
    with owner.lock:
        owner.worker.supersede(cancel_request=True)
        owner.n_data = 0  # a reset: nothing left to fit
    owner.gate.set()
    assert owner.worker.wait_finished(1, TIMEOUT) and owner.worker.wait_idle(TIMEOUT)
    (result,) = owner.results
    assert result.superseded and result.estimate is None and result.error == ""
    assert owner.worker.superseded == 1 and owner.worker.generation == 1


def test_supersede_can_cancel_or_keep_a_pending_request(owner):
    owner.n_data = 2
    owner.worker.request()
    assert owner.worker.wait_running(TIMEOUT)
    owner.worker.request()
    owner.worker.supersede(cancel_request=True)  # a reset drops the request too
    assert not owner.worker.requested
    owner.worker.request()
    owner.worker.supersede()  # a new map keeps it: the next update runs on the new map's data
    assert owner.worker.requested and len(owner.fits) == 1, "no second fit while one runs"
    owner.gate.set()
    assert owner.worker.wait_finished(2, TIMEOUT) and owner.worker.wait_idle(TIMEOUT)
    assert [r.superseded for r in owner.results] == [True, False]
    assert owner.results[1].job.generation == owner.worker.generation == 2


def test_a_full_request_makes_the_coalesced_update_full():
    worker = UpdateWorker(lambda: None, lambda r: None)
    worker.request()
    worker.request(full=True)
    worker.request()
    assert worker.take_full() and not worker.take_full()  # asked once, taken once


def test_a_request_with_nothing_to_fit_is_dropped(owner):
    owner.worker.request()  # n_data == 0: prepare returns None
    assert owner.worker.wait_idle(TIMEOUT)
    assert owner.worker.started == owner.worker.finished == 0 and owner.results == []


def test_a_failing_fit_is_reported_and_later_updates_still_run():
    calls = []

    def fit(job: UpdateJob) -> Estimate:
        calls.append(job)
        if len(calls) == 1:
            raise IRLDError("the data have no transitions")
        if len(calls) == 2:
            raise ZeroDivisionError("float division by zero")
        return _estimate(1)

    o = Owner(fit=fit)
    o.n_data = 1
    try:
        for i in range(3):
            o.worker.request()
            assert o.worker.wait_finished(i + 1, TIMEOUT)
        errors = [r.error for r in o.results]
        assert errors == ["the data have no transitions", "ZeroDivisionError: float division by zero", ""]
        assert o.results[0].estimate is None and o.results[2].estimate is not None
    finally:
        assert o.worker.close(timeout=TIMEOUT)


def test_close_joins_an_idle_worker_and_drops_a_running_result(owner):
    owner.n_data = 1
    owner.worker.request()
    assert owner.worker.wait_running(TIMEOUT)
    assert not owner.worker.close(timeout=0.05)  # the fit is still blocked
    owner.gate.set()
    assert owner.worker.close(timeout=TIMEOUT)
    assert owner.results == [], "a result after close is not handed on"
    owner.worker.request()  # after close: ignored, nothing runs
    assert owner.worker.wait_idle(TIMEOUT) and owner.worker.started == 1


def test_a_failing_result_handler_does_not_stop_the_worker():
    seen = []

    def on_result(result: UpdateResult) -> None:
        seen.append(result)
        if len(seen) == 1:
            raise RuntimeError("handler bug")

    o = Owner(fit=lambda job: _estimate(0))
    assert o.worker.close(timeout=TIMEOUT)
    o.worker = UpdateWorker(o.prepare, on_result, lock=o.lock, fit=lambda job: _estimate(0))
    o.worker.start()
    o.n_data = 1
    try:
        o.worker.request()
        assert o.worker.wait_finished(1, TIMEOUT)
        o.worker.request()
        assert o.worker.wait_finished(2, TIMEOUT) and len(seen) == 2
    finally:
        assert o.worker.close(timeout=TIMEOUT)


def test_current_estimate_records_results():
    cur = CurrentEstimate()
    z = np.zeros(3, dtype=np.int64)
    job = UpdateJob(0, designed_map(), EstimatorConfig(method="mle"), Transitions(z, z, z, z), 7, 99, 3)
    assert not cur.apply(UpdateResult(job, None, "bad data"))
    assert cur.last_result == "failed: bad data" and cur.estimate is None
    assert not cur.apply(UpdateResult(job, None, superseded=True))
    assert cur.last_result.startswith("superseded")
    assert cur.apply(UpdateResult(job, _estimate(0), latency_s=0.5))
    assert (cur.seq, cur.stamp_ns, cur.n_transitions, cur.updates, cur.last_latency_s) == (7, 99, 3, 1, 0.5)
    assert cur.last_result.startswith("ok: mle on 3 transitions")
    assert cur.warm_start_for(designed_map()) is cur.estimate
    snap = cur.snapshot(fingerprint=bytes(32), config=job.config)
    restored = CurrentEstimate()
    restored.restore(snap, "there")
    assert (restored.seq, restored.stamp_ns, restored.n_transitions) == (7, 99, 3)
    np.testing.assert_array_equal(restored.estimate.theta, cur.estimate.theta)
    assert restored.last_result == "restored from there"
    cur.clear("reset")
    assert (
        cur.estimate is None and cur.seq == -1 and cur.last_result == "reset" and cur.snapshot(fingerprint=b"", config=job.config) is None
    )


def test_fit_job_is_the_estimator_fit():
    from irld_ros.core.estimators import IRLDProblem, make_estimator

    tm = designed_map()
    data = Transitions(np.array([0, 1]), np.array([1, 1]), np.array([1, 2]), np.array([0, 0]))
    cfg = EstimatorConfig(method="mle")
    job = UpdateJob(0, tm, cfg, data, 1, 0, 2)
    ref = make_estimator("mle").fit(IRLDProblem.create(tm, cfg), data)
    np.testing.assert_array_equal(fit_job(job).probs, ref.probs)
    assert failure_message(IRLDError("one sentence")) == "one sentence"
    assert failure_message(ValueError("x")) == "ValueError: x"
