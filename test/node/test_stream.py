"""The one stream of samples (irld_ros.node.stream): admission in order, then the pairing rules."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from irld_ros import interfaces as I
from irld_ros.core.geometry import GridGeometry
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.pairing import PairingSettings
from irld_ros.node.stream import POSE_WITH_COVARIANCE_VALUES, SampleStream

MAP = designed_map()
GEOMETRY = GridGeometry(7, 7)
S = 1_000_000_000


def stream(**options) -> tuple[SampleStream, Counter]:
    rejected: Counter = Counter()
    return SampleStream(MAP, GEOMETRY, PairingSettings(), rejected=rejected, **options), rejected


def pose(x: float, y: float = 6.5, z: float = 0.0) -> tuple[float, ...]:
    return (x, y, z, 0.0, 0.0, 0.0, 1.0)


def right(linear_z: float = 0.0, angular_z: float = 0.0) -> tuple[float, ...]:
    return (1.0, 0.0, linear_z, 0.0, 0.0, angular_z)


@pytest.mark.parametrize(
    ("values", "reason"),
    [
        (right(linear_z=math.nan), I.ACTION_NOT_FINITE),
        (right(angular_z=math.inf), I.ACTION_NOT_FINITE),
        ((1e9, 0, 0, 0, 0, 0), I.ACTION_NOT_FINITE),
    ],
    ids=["nan_linear_z", "inf_angular", "too_fast"],
)
def test_an_action_with_any_non_finite_value_or_an_impossible_speed_is_refused(values, reason):
    s, rejected = stream()
    assert s.action("map", 0, values, 1) == [] and rejected == {reason: 1}


def test_admission_checks_frame_then_time_then_values_then_the_map():
    s, rejected = stream(max_future_ns=S)
    assert s.pose("odom", 5 * S, pose(math.nan), 1, now_ns=0) == []  # the frame first
    assert s.pose("map", 5 * S, pose(math.nan), 2, now_ns=0) == []  # then the clock
    assert s.pose("map", 0, pose(0.5, z=math.nan), 3, now_ns=0) == []  # any value not finite
    assert s.pose("map", 0, pose(99.0), 4, now_ns=0) == []  # off the map
    assert rejected == {I.WRONG_FRAME: 1, I.IN_FUTURE: 1, I.POSE_NOT_FINITE: 1, I.POSE_OFF_MAP: 1}
    assert "frame_id 'odom', expected 'map'" in s.details[I.WRONG_FRAME]


def test_a_bag_without_a_clock_skips_only_the_time_check():
    s, rejected = stream(max_future_ns=S)
    s.pose("map", 10**18, pose(0.5), 1)
    s.action("map", 10**18, right(), 2)
    assert rejected == {} and s.paired == 1


def test_paired_samples_make_transitions_and_a_covariance_sets_the_pose_std():
    s, rejected = stream(observation_model=True)
    covariance = [0.0] * 36
    covariance[0] = covariance[7] = 0.04  # var_x = var_y = 0.04 m^2: std 0.2 m
    out = []
    for i, x in enumerate((0.5, 1.5, 2.5)):
        values = (*pose(x), *covariance)
        assert len(values) == POSE_WITH_COVARIANCE_VALUES
        out += s.pose("map", i * S // 2, values, 2 * i)
        out += s.action("map", i * S // 2, right(), 2 * i + 1)
    assert [(t.s, t.s_next) for t in out] == [(MAP.state_of(0, 0), MAP.state_of(0, 1)), (MAP.state_of(0, 1), MAP.state_of(0, 2))]
    assert out[0].pose.std == pytest.approx(0.2) and rejected == {}


def test_a_sample_stamped_ahead_of_the_clock_does_not_make_the_good_samples_after_it_out_of_order():
    """A pose and action stamped 0.9 s ahead of the clock (within max_future) amid a 40 Hz
    walk: the 36 good pairs stamped before it, which come after it, are all taken; it waits
    until a sample of its topic stamped after it comes, and is taken then, in stamp order."""
    s, rejected = stream(max_future_ns=S)
    now, dt = 100 * S, S // 40
    formed = []

    def pair(t: int, x: float, published: int, clock: int) -> None:
        formed.extend(s.pose("map", t, pose(x), published, now_ns=clock))
        formed.extend(s.action("map", t, (0.0,) * 6, published, now_ns=clock))

    pair(now - dt, 0.5, 1, now)
    pair(now + 9 * S // 10, 3.5, 2, now)  # 0.9 s ahead of the clock, in another cell
    for i in range(36):
        t = now + i * dt
        pair(t, 0.5, 3 + i, t + 5_000_000)  # stamped before it, taken after it
    assert not rejected, dict(rejected)
    assert len(formed) == 36 and all(t.s == t.s_next == MAP.state_of(0, 0) for t in formed)
    pair(now + S, 0.5, 50, now + S)  # after it: it is taken first, in stamp order
    assert not rejected.get(I.OUT_OF_ORDER) and not rejected.get(I.DUPLICATE)
    assert [t.stamp_ns for t in formed] == sorted(t.stamp_ns for t in formed)


def test_a_sample_held_ahead_of_the_clock_is_taken_once_the_clock_passes_it():
    s, rejected = stream(max_future_ns=S)
    s.pose("map", 0, pose(0.5), 1, now_ns=0)
    s.action("map", 0, (0.0,) * 6, 1, now_ns=0)
    s.pose("map", S // 2, pose(0.5), 2, now_ns=0)  # ahead: held
    s.action("map", S // 2, (0.0,) * 6, 2, now_ns=0)
    assert s.release(0, clock_ns=S // 4) == []
    (tr,) = s.release(0, clock_ns=S // 2)
    assert tr.stamp_ns == S // 2 and not rejected


def test_an_episode_command_waits_for_a_sample_published_before_it_and_held_ahead_of_the_clock():
    s, rejected = stream(max_future_ns=S)
    s.pose("map", 0, pose(0.5), 1, now_ns=0, received_ns=0)
    s.action("map", 0, (0.0,) * 6, 1, now_ns=0, received_ns=0)
    s.pose("map", S // 2, pose(0.5), 2, now_ns=0, received_ns=0)  # its episode's last pose, stamped ahead: held
    s.action("map", S // 2, (0.0,) * 6, 2, now_ns=0, received_ns=0)
    assert s.hold_command("end", 3, received_ns=0)
    assert s.release(10 * S, clock_ns=0) == [] and s.episodes_ended == 0, "quiet, but a sample before the end waits ahead"
    (tr,) = s.release(10 * S, clock_ns=S)
    assert tr.stamp_ns == S // 2 and s.episodes_ended == 1 and not rejected


@pytest.mark.parametrize("late", ["action", "pose"])
def test_an_end_waits_for_the_partners_of_the_samples_published_before_it(late):
    """A reliable reader repairs a lost sample only at its writer's next heartbeat (Fast DDS:
    3 s), holding back the samples after it: the last actions (or poses) of an episode may
    come seconds after the other topic and the "end".  Quiet for a reorder window is not
    enough to apply the end: the samples waiting for their partner would go on unpaired (or
    pair after the end, in an episode of their own) and a transition be lost."""
    window = S // 5
    s, rejected = stream(reorder_window_ns=window)
    sent = {
        "pose": [(s.pose, i * S // 100, pose(x), 2 * i) for i, x in enumerate((0.5, 1.5, 2.5))],
        "action": [(s.action, i * S // 100, right(), 2 * i + 1) for i in range(3)],
    }
    on_time = "pose" if late == "action" else "action"
    out = []
    for take, stamp, values, published in [sent["pose"][0], sent["action"][0], *sent[on_time][1:]]:
        out += take("map", stamp, values, published, received_ns=0)
    assert s.hold_command("end", 10, received_ns=0)
    out += s.release(S // 2)  # quiet for 2.5 windows, two samples still wait for their partner
    for take, stamp, values, published in sent[late][1:]:
        out += take("map", stamp, values, published, received_ns=S)
    out += s.release(S + window)
    assert [(t.s, t.s_next) for t in out] == [(MAP.state_of(0, 0), MAP.state_of(0, 1)), (MAP.state_of(0, 1), MAP.state_of(0, 2))]
    assert s.episodes_ended == 1 and not rejected
