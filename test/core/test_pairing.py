"""The one pairing rule (irld_ros.core.pairing): the pairer, the episode assembler, the settings."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from irld_ros.core.errors import ParameterError
from irld_ros.core.gridworld import successors
from irld_ros.core.maps.thesis import designed_map
from irld_ros.core.pairing import (
    REORDER_BOUND,
    UNOBSERVED,
    EpisodeAssembler,
    PairedSample,
    PairingSettings,
    ReorderWindow,
    SamplePairer,
    Transition,
    to_transitions,
)
from irld_ros.interfaces import (
    ACTION_WITHOUT_POSE,
    BAD_EPISODE_COMMAND,
    DUPLICATE,
    IMPOSSIBLE_MOVE,
    OUT_OF_ORDER,
    PENDING_OVERFLOW,
    POSE_WITHOUT_ACTION,
    REJECTION_REASONS,
)

MS = 1_000_000
S = 1000 * MS
MAP = designed_map()
SUCC = successors(MAP)
st = MAP.state_of


def _pairer(**settings) -> tuple[SamplePairer, Counter]:
    rejected: Counter = Counter()
    return SamplePairer(PairingSettings(**settings), rejected=rejected), rejected


def _assembler(**settings) -> tuple[EpisodeAssembler, Counter]:
    rejected: Counter = Counter()
    return EpisodeAssembler(SUCC, PairingSettings(**settings), rejected=rejected), rejected


# ------------------------------------------------------------------ settings


def test_settings_check_their_values():
    assert PairingSettings().tolerance_ns == 5 * MS and PairingSettings(episode_gap=1.5).gap_ns == 1500 * MS
    with pytest.raises(ParameterError, match=r"episode_gap must be >= 0.001, got 0"):
        PairingSettings(episode_gap=0)
    with pytest.raises(ParameterError, match=r"pairing_tolerance must be >= 0, got -0.1"):
        PairingSettings(pairing_tolerance=-0.1)
    with pytest.raises(ParameterError, match=r"max_pending must be an integer, got 2.5"):
        PairingSettings(max_pending=2.5)
    with pytest.raises(ParameterError, match=r"step_period must be >= 0, got -1"):
        PairingSettings(step_period=-1)
    with pytest.raises(ParameterError, match=r"pose_only must be true or false, got 1"):
        PairingSettings(pose_only=1)


def test_settings_of_an_object_with_the_same_attribute_names():
    class Node:
        stay_speed, pairing_tolerance, episode_gap, max_pending, other = 0.2, 0.01, 3.0, 7, "ignored"
        step_period, pose_only = 0.5, True

    assert PairingSettings.of(Node()) == PairingSettings(
        stay_speed=0.2, pairing_tolerance=0.01, episode_gap=3.0, max_pending=7, step_period=0.5, pose_only=True
    )


def test_every_counted_reason_is_an_interface_reason():
    for reason in (
        ACTION_WITHOUT_POSE,
        BAD_EPISODE_COMMAND,
        DUPLICATE,
        IMPOSSIBLE_MOVE,
        OUT_OF_ORDER,
        PENDING_OVERFLOW,
        POSE_WITHOUT_ACTION,
    ):
        assert reason in REJECTION_REASONS


# ------------------------------------------------------------------ pairer


def test_pairing_is_by_stamp_not_arrival_order():
    pairer, rejected = _pairer(pairing_tolerance=0.002)
    out = [
        pairer.add_pose(10 * MS, 1, 100),
        pairer.add_pose(20 * MS, 2, 101),
        pairer.add_action(10 * MS + MS // 2, 3),
        pairer.add_action(20 * MS, 4),
    ]
    assert out[:2] == [[], []]
    assert out[2:] == [[PairedSample(10 * MS, 1, 3, 100)], [PairedSample(20 * MS, 2, 4, 101)]]  # published when the pose was
    assert not rejected and pairer.paired == 2 and pairer.pending == (0, 0)


def test_tolerance_bounds_the_stamp_difference():
    pairer, rejected = _pairer(pairing_tolerance=0.002)
    assert pairer.add_pose(0, 1) == []
    assert pairer.add_action(2 * MS + 1, 0) == [PairedSample(0, 1, UNOBSERVED)]  # 1 ns beyond the tolerance: goes on unpaired
    assert rejected == {}  # the assembler counts it where it costs a transition
    assert pairer.add_pose(4 * MS + 1, 2) == [PairedSample(4 * MS + 1, 2, 0)]  # exactly the tolerance
    exact, _ = _pairer(pairing_tolerance=0.0)
    exact.add_pose(0, 1)
    assert exact.add_action(1, 0) == [PairedSample(0, 1, UNOBSERVED)]


def test_duplicates_and_out_of_order_stamps_are_rejected_per_topic():
    pairer, rejected = _pairer(pairing_tolerance=0.002)
    pairer.add_pose(10 * MS, 1)
    pairer.add_pose(10 * MS, 1)
    pairer.add_pose(5 * MS, 1)
    pairer.add_action(30 * MS, 0)  # the pose at 10 ms can no longer pair
    pairer.add_action(30 * MS, 0)
    pairer.add_action(29 * MS, 0)
    assert rejected == {DUPLICATE: 2, OUT_OF_ORDER: 2}
    assert pairer.add_pose(30 * MS, 7) == [PairedSample(30 * MS, 7, 0)]


def test_waiting_samples_older_than_a_new_pair_expire():
    pairer, rejected = _pairer(pairing_tolerance=0.002)
    for t in (0, 100, 200):
        pairer.add_pose(t * MS, 1)
    # the poses at 0 and 100 ms lost their actions: they come out first, unpaired
    assert pairer.add_action(200 * MS, 4) == [
        PairedSample(0, 1, UNOBSERVED),
        PairedSample(100 * MS, 1, UNOBSERVED),
        PairedSample(200 * MS, 1, 4),
    ]
    assert rejected == {} and pairer.pending == (0, 0)


def test_pairing_queues_are_bounded():
    pairer, rejected = _pairer(max_pending=5)
    for i in range(12):
        pairer.add_pose(i * 10 * MS, i)
    assert pairer.pending == (5, 0) and rejected == {PENDING_OVERFLOW: 7}
    pairer.configure(PairingSettings(max_pending=2))
    pairer.add_pose(200 * MS, 0)
    assert pairer.pending == (2, 0) and rejected[PENDING_OVERFLOW] == 11


def test_flush_counts_what_never_found_a_partner():
    pairer, rejected = _pairer()
    pairer.add_pose(0, 1)
    pairer.add_action(S, 0)
    pairer.add_pose(2 * S, 1)
    assert pairer.flush() == [PairedSample(2 * S, 1, UNOBSERVED)]
    assert rejected == {ACTION_WITHOUT_POSE: 1} and pairer.pending == (0, 0)


def test_release_hands_on_the_poses_published_before_a_command():
    pairer, rejected = _pairer()
    pairer.add_pose(0, 1, 10)
    pairer.add_pose(S, 2, 20)
    assert pairer.release(15) == [PairedSample(0, 1, UNOBSERVED, 10)] and pairer.pending == (1, 0)
    assert rejected == {}


def test_pose_only_poses_are_samples_at_once_and_actions_are_ignored():
    pairer, rejected = _pairer(pose_only=True)
    assert pairer.add_pose(0, 1) == [PairedSample(0, 1, UNOBSERVED)]
    assert pairer.add_action(0, 3) == [] and pairer.add_pose(0, 1) == []
    assert rejected == {DUPLICATE: 1} and pairer.pending == (0, 0) and pairer.flush() == []


# ------------------------------------------------------------------ episodes


def test_l_plus_one_samples_give_l_transitions():
    asm, rejected = _assembler()
    samples = [PairedSample(0, st(0, 0), 1), PairedSample(S // 2, st(0, 1), 1), PairedSample(S, st(0, 2), 4)]
    out = [asm.add(s) for s in samples]
    assert [tr for tr, _ in out] == [None, Transition(st(0, 0), 1, st(0, 1), 0, S // 2), Transition(st(0, 1), 1, st(0, 2), 0, S)]
    assert not rejected and asm.episodes_seen == 1


def test_episodes_split_on_time_gaps_and_impossible_moves():
    asm, rejected = _assembler(episode_gap=0.1)
    samples = [(0, st(0, 0), 1), (10, st(0, 1), 2), (20, st(1, 1), 4), (500, st(5, 5), 0), (510, st(3, 3), 0), (520, st(2, 3), 4)]
    out = [asm.add(PairedSample(t * MS, s, a)) for t, s, a in samples]
    assert [tr[:4] if tr else None for tr, _ in out] == [
        None,
        (st(0, 0), 1, st(0, 1), 0),
        (st(0, 1), 2, st(1, 1), 0),
        None,  # 480 ms after the last sample: a new episode
        None,  # (5, 5) -> (3, 3): no single move; a new episode
        (st(3, 3), 0, st(2, 3), 2),
    ]
    assert [ended for _, ended in out] == [False, False, False, True, True, False]
    assert rejected == {IMPOSSIBLE_MOVE: 1} and asm.episodes_seen == 3 and asm.gap_splits == 1


def test_a_gap_of_exactly_episode_gap_continues_the_episode():
    asm, _ = _assembler(episode_gap=0.5)
    asm.add(PairedSample(0, st(0, 0), 1))
    tr, ended = asm.add(PairedSample(S // 2, st(0, 1), 1))
    assert tr is not None and not ended


def test_commands_apply_before_the_first_sample_published_after_them():
    asm, rejected = _assembler()
    asm.add(PairedSample(0, st(0, 0), 1, source_ns=1))
    assert asm.command(" END\n", published=5)  # case and blanks ignored
    assert asm.command("start", published=6)
    assert not asm.command("pause", published=7) and rejected == {BAD_EPISODE_COMMAND: 1}
    # the sample published at 3, before the "end", still continues the episode although it is added after it
    tr, ended = asm.add(PairedSample(S // 2, st(0, 1), 1, source_ns=3))
    assert tr == Transition(st(0, 0), 1, st(0, 1), 0, S // 2) and not ended and asm.held_commands == 2
    tr, ended = asm.add(PairedSample(S, st(0, 2), 1, source_ns=8))  # published after both: a new episode
    assert tr is None and ended and asm.held_commands == 0 and asm.episode == 1


def test_apply_commands_applies_the_held_ones_at_once():
    asm, _ = _assembler()
    asm.add(PairedSample(0, st(0, 0), 1, source_ns=1))
    asm.command("end", published=2)
    asm.command("end", published=3)
    assert asm.apply_commands(before=3) == 1 and asm.held_commands == 1 and not asm.in_episode
    assert asm.apply_commands() == 0 and asm.held_commands == 0


def test_held_commands_are_bounded():
    asm, _ = _assembler(max_pending=2)  # a node far behind holds many commands taken ahead of their samples
    asm.add(PairedSample(0, st(0, 0), 1, source_ns=1))
    for t in range(2, REORDER_BOUND + 3):
        asm.command("start", published=t)
    assert asm.held_commands == REORDER_BOUND and not asm.in_episode  # the oldest was applied at once


def test_a_command_published_before_the_open_episode_began_has_no_effect():
    asm, _ = _assembler()
    asm.add(PairedSample(0, st(0, 0), 4, source_ns=10))
    asm.command("start", published=5)  # came late: the episode it starts began at 10
    tr, ended = asm.add(PairedSample(S // 2, st(0, 0), 4, source_ns=20))
    assert tr is not None and not ended and asm.late_commands == 1
    asm.command("end", published=25)
    assert asm.add(PairedSample(S, st(0, 0), 4, source_ns=30)) == (None, True) and asm.late_commands == 1


def test_restart_forgets_held_commands_and_the_open_episode():
    asm, _ = _assembler()
    asm.add(PairedSample(0, st(0, 0), 1))
    asm.command("end", published=5)
    asm.restart()
    assert asm.held_commands == 0 and not asm.in_episode


def test_the_last_pose_without_an_action_completes_the_last_transition():
    asm, _ = _assembler()
    samples = [PairedSample(0, st(0, 0), 1), PairedSample(S // 2, st(0, 1), 1), PairedSample(S, st(0, 2), UNOBSERVED)]
    out = [asm.add(s)[0] for s in samples]
    assert out[1:] == [Transition(st(0, 0), 1, st(0, 1), 0, S // 2), Transition(st(0, 1), 1, st(0, 2), 0, S)]


def test_a_pose_without_action_only_continues_the_episode_unless_pose_only():
    samples = [PairedSample(0, st(0, 0), 1), PairedSample(S // 2, st(0, 1), UNOBSERVED), PairedSample(S, st(0, 2), 4)]
    asm, rejected = _assembler()
    assert [asm.add(s)[0] for s in samples] == [None, Transition(st(0, 0), 1, st(0, 1), 0, S // 2), None]
    assert rejected == {POSE_WITHOUT_ACTION: 1}  # the transition from (0, 1) is lost
    asm, rejected = _assembler()
    assert [asm.add(s)[0] for s in samples[:2]] == [None, Transition(st(0, 0), 1, st(0, 1), 0, S // 2)]
    assert asm.end() and rejected == {}  # a last pose without action: nothing lost
    asm, _ = _assembler(pose_only=True)
    assert [asm.add(s)[0] for s in samples][2] == Transition(st(0, 1), UNOBSERVED, st(0, 2), 0, S)


def test_a_tracker_stream_is_thinned_to_one_step_per_step_period():
    # 20 Hz poses, steps of 0.5 s: the person is in cell i for [i/2, (i+1)/2) s
    asm, _ = _assembler(step_period=0.5)
    out = []
    for k in range(31):
        t = k * S // 20 + (MS if k % 3 == 0 else 0)  # a stamp a little late now and then
        tr, _ = asm.add(PairedSample(t, st(0, k // 10), 1))
        out += [tr] if tr is not None else []
    assert [(tr.s, tr.s_next) for tr in out] == [(st(0, 0), st(0, 1)), (st(0, 1), st(0, 2)), (st(0, 2), st(0, 3))]
    assert [tr.stamp_ns for tr in out] == [S // 2, S, 3 * S // 2 + MS]


def test_a_step_with_no_sample_near_its_time_ends_the_episode():
    asm, _ = _assembler(step_period=0.5)
    asm.add(PairedSample(0, st(0, 0), 1))
    assert asm.add(PairedSample(S // 2, st(0, 1), 1))[0] is not None
    tr, ended = asm.add(PairedSample(S + S // 2 + 10 * MS, st(0, 3), 1))  # the step at 1 s has no sample: 2 cells apart
    assert tr is None and ended and asm.gap_splits == 1 and asm.episode == 1


def test_a_sample_after_a_lost_one_opens_a_new_episode_unless_step_times_say_no_step_was_lost():
    asm, _ = _assembler()
    asm.add(PairedSample(0, st(0, 0), 1))
    assert asm.add(PairedSample(S // 2, st(0, 1), 1))[0] is not None
    tr, ended = asm.add(PairedSample(S, st(0, 2), 1, after_loss=True))  # one step apart, but a step between was lost
    assert tr is None and ended and asm.episode == 1 and asm.gap_splits == 1
    tracker, _ = _assembler(step_period=0.5)  # 20 Hz samples of 0.5 s steps: a lost sample within a step loses no step
    tracker.add(PairedSample(0, st(0, 0), 1))
    tr, ended = tracker.add(PairedSample(S // 2 + S // 20, st(0, 1), 1, after_loss=True))
    assert tr is not None and not ended and tracker.episode == 0


def test_the_reorder_window_holds_each_sample_for_its_length_after_receipt():
    window = ReorderWindow(200 * MS, bound=3)
    window.push([PairedSample(0, 1, 1, source_ns=5)], received_ns=100 * MS)
    window.push([PairedSample(1, 2, 1, source_ns=6)], received_ns=150 * MS)
    assert window.front_source_ns == 5 and window.due(299 * MS) is None
    assert window.due(300 * MS).source_ns == 5 and window.due(300 * MS) is None and window.due(350 * MS).source_ns == 6
    window.push([PairedSample(i, 1, 1, source_ns=i) for i in range(4)], received_ns=0)
    assert window.due(-(10**9)).source_ns == 0, "beyond the bound the oldest is due at once"
    assert window.due(None).source_ns == 1 and len(window) == 2, "None: everything is due"
    bag = ReorderWindow(200 * MS)
    bag.push([PairedSample(0, 1, 1)], received_ns=None)
    assert bag.due(0) is not None, "received at no known time (a bag): due at once"


def test_held_commands_are_due_a_window_after_receipt_and_kept_in_publication_order():
    asm, _ = _assembler()
    assert asm.command("start", 30, received=100) and asm.command("end", 20, received=150)
    assert asm.newest_due(250, window_ns=200) is None and asm.newest_due(300, window_ns=200) == 30
    assert asm.newest_due(None, window_ns=200) == 30
    asm.add(PairedSample(0, st(0, 0), 1, source_ns=10))
    assert asm.apply_commands(25) == 1 and asm.held_commands == 1, "the end (published at 20) applied, the start waits"


def test_episode_ids_continue_from_next_episode():
    rejected: Counter = Counter()
    asm = EpisodeAssembler(SUCC, PairingSettings(), rejected=rejected, next_episode=7)
    asm.add(PairedSample(0, st(0, 0), 1))
    tr, _ = asm.add(PairedSample(S // 2, st(0, 1), 4))
    assert tr.episode == 7


# ------------------------------------------------------------------ streams


def _walk(rng, n_episodes=5, length=8, period=S // 2, gap=3 * S, jitter=0.2):
    """A person's samples along row 0 of the designed map with commands, irregular rate."""
    poses, actions, commands, t = [], [], [], 0
    for _ in range(n_episodes):
        commands.append((t - period // 4, "start"))
        for i in range(length + 1):
            poses.append((t, st(0, i % 7)))
            actions.append((t + int(rng.integers(-MS, MS)), 1 if i < length else 4))
            last = t
            t += int(period * rng.uniform(1 - jitter, 1 + jitter))
        commands.append((last + period // 4, "end"))
        t = last + period + gap
    return poses, actions, commands


def _run(poses, actions, commands, order, settings):
    """Feed the streams in ``order`` (a sequence of topic names); the transitions formed."""
    rejected: Counter = Counter()
    pairer = SamplePairer(settings, rejected=rejected)
    asm = EpisodeAssembler(SUCC, settings, rejected=rejected)
    queues = {"pose": list(poses), "action": list(actions), "episode": list(commands)}
    out = []
    for topic in order:
        item = queues[topic].pop(0)
        if topic == "episode":
            asm.command(item[1], published=item[0])
            continue
        samples = pairer.add_pose(item[0], item[1], item[0]) if topic == "pose" else pairer.add_action(item[0], item[1], item[0])
        for sample in samples:
            tr, _ = asm.add(sample)
            if tr is not None:
                out.append(tr)
    return out, rejected


def test_the_transitions_do_not_depend_on_how_the_topics_interleave():
    """Each topic arrives in order, the topics in any order relative to each other."""
    rng = np.random.default_rng(0)
    poses, actions, commands = _walk(rng)
    del poses[12], actions[30]  # a lost pose and a lost action
    settings = PairingSettings(pairing_tolerance=0.002)
    by_time = sorted([(p[0], "pose") for p in poses] + [(a[0], "action") for a in actions] + [(c[0], "episode") for c in commands])
    expected, rejected = _run(poses, actions, commands, [topic for _, topic in by_time], settings)
    # a lost pose costs the two transitions it is part of, a lost action only the one it starts
    assert len(expected) == 5 * 8 - 3
    assert rejected == {POSE_WITHOUT_ACTION: 1, ACTION_WITHOUT_POSE: 1}
    for trial in range(30):
        order = ["pose"] * len(poses) + ["action"] * len(actions)
        rng.shuffle(order)
        # commands reach the subscriber no earlier than the samples published before them
        got, _ = _run(poses, actions, [], order, settings)
        assert got == expected, trial  # the time gaps alone separate these episodes


def test_an_end_that_overtakes_the_last_samples_of_its_episode_does_not_cut_it():
    rng = np.random.default_rng(1)
    poses, actions, commands = _walk(rng, n_episodes=2, gap=S // 4)  # episodes closer than episode_gap
    settings = PairingSettings()
    by_time = sorted([(p[0], 0, "pose") for p in poses] + [(a[0], 0, "action") for a in actions] + [(c[0], 0, "episode") for c in commands])
    expected, _ = _run(poses, actions, commands, [topic for *_, topic in by_time], settings)
    assert [tr.episode for tr in expected] == [0] * 8 + [1] * 8  # only the commands separate them
    # every command delivered first, before any sample: they still apply by publication time
    early, _ = _run(
        poses, actions, commands, ["episode"] * len(commands) + [topic for *_, topic in by_time if topic != "episode"], settings
    )
    assert early == expected


def test_to_transitions_keeps_order_and_episodes():
    data = to_transitions([Transition(0, 1, 1, 3, 10), Transition(1, 4, 1, 3, 20), Transition(5, 2, 12, 4, 30)])
    assert data.s.tolist() == [0, 1, 5] and data.a.tolist() == [1, 4, 2] and data.s_next.tolist() == [1, 1, 12]
    assert data.episode.tolist() == [3, 3, 4] and len(to_transitions([])) == 0


def _irregular_walk(cells: list[tuple[int, int]], actions: list[int], periods: list[float], rate: float) -> list[PairedSample]:
    """A person walking cell centre to cell centre (in the next cell from half-way through
    each move) with irregular step periods (s), seen at ``rate`` Hz with the intended action."""
    starts = np.concatenate([[0.0], np.cumsum(periods)])
    samples, t = [], 0.0
    while t < starts[-1]:
        j = int(np.searchsorted(starts, t, side="right")) - 1
        f = (t - starts[j]) / periods[j]
        samples.append(PairedSample(int(round(t * S)), st(*cells[j + (f >= 0.5)]), actions[j]))
        t += 1.0 / rate
    samples.append(PairedSample(int(round(t * S)), st(*cells[-1]), actions[-1]))
    return samples


def test_steps_follow_a_person_whose_pace_drifts_against_the_tracker():
    """Rule 2: each new intended action re-times the step clock, and a step's action is the
    one the person shows while leaving its cell.  With the clock alone (t0 + j step_period)
    the same walk, its steps 20 % slower than the step period, gave 14 transitions for its
    12 steps at 10, 20 and 30 Hz, 7 of them wrong."""
    cells = [(0, 0), (0, 1), (1, 1), (1, 2), (0, 2), (0, 3), (1, 3), (1, 4), (0, 4), (0, 5), (1, 5), (1, 6), (0, 6)]
    actions = [1, 2, 1, 0, 1, 2, 1, 0, 1, 2, 1, 0, 4]  # right, down, right, up, ...
    periods = [0.62, 0.6, 0.61, 0.58, 0.6, 0.62, 0.59, 0.6, 0.61, 0.6, 0.62, 0.6]  # slower than the 0.5 s step period
    for rate in (10.0, 20.0, 30.0):
        asm, rejected = _assembler(step_period=0.5)
        out = [tr for tr in (asm.add(s)[0] for s in _irregular_walk(cells, actions, periods, rate)) if tr is not None]
        assert [(tr.s, tr.a, tr.s_next) for tr in out] == [(st(*c), a, st(*n)) for c, a, n in zip(cells, actions, cells[1:])], rate
        assert not rejected and asm.gap_splits == 0


def test_a_straight_walk_at_an_uneven_pace_keeps_its_steps():
    """A run of one action shows no change of intent, so the clock alone times its steps:
    a pace within 10 % of the step period either side stays within half a step."""
    cells = [(0, c) for c in range(7)]
    periods = [0.55, 0.45, 0.55, 0.45, 0.55, 0.45]
    asm, rejected = _assembler(step_period=0.5)
    out = [tr for tr in (asm.add(s)[0] for s in _irregular_walk(cells, [1] * 7, periods, 20.0)) if tr is not None]
    assert [(tr.s, tr.s_next) for tr in out] == [(st(0, c), st(0, c + 1)) for c in range(6)] and not rejected


def test_a_one_sample_flicker_of_the_action_takes_no_step():
    """A joystick read as another direction for one sample mid-step: no step, no re-timing;
    the step's action is still the one the person shows when leaving the cell."""
    asm, rejected = _assembler(step_period=0.5)
    samples = [PairedSample(k * S // 20, st(0, k // 10), 1) for k in range(21)]
    samples[5] = PairedSample(5 * S // 20, st(0, 0), 2)  # "down" for one sample
    out = [tr for tr in (asm.add(s)[0] for s in samples) if tr is not None]
    assert [(tr.s, tr.a, tr.s_next) for tr in out] == [(st(0, 0), 1, st(0, 1)), (st(0, 1), 1, st(0, 2))] and not rejected
