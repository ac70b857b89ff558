"""The sim's lockstep command gate without ROS (ballbot_sim.lockstep): which command advances
the plants, which are dropped or ignored, and when the awaited measurement is re-sent."""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_sim.lockstep import STALE_NS, LockstepGate, Verdict

MS = 1_000_000
T = 20 * MS


def test_one_plant_advances_on_the_command_of_the_awaited_instant_only():
    gate = LockstepGate(1, resend_timeout_ns=100 * MS)
    assert gate.offer(0, 5 * T, [1, 2, 3], 5 * T, running=False) is Verdict.IGNORED  # not started
    assert gate.offer(0, 4 * T, [1, 2, 3], 5 * T, running=True) is Verdict.IGNORED   # old answer
    assert gate.offer(0, 5 * T, [1, 2, 3], 5 * T, running=True) is Verdict.COMPLETE
    (u,) = gate.take()
    assert np.array_equal(u, [1.0, 2.0, 3.0])
    assert gate.waiting() == [0]


def test_future_and_stale_stamps_are_dropped_and_the_window_edges_kept():
    gate = LockstepGate(1, resend_timeout_ns=100 * MS)
    t = 3 * STALE_NS
    assert gate.offer(0, t + 1, [0, 0, 0], t, True) is Verdict.FUTURE
    assert gate.offer(0, t - STALE_NS - 1, [0, 0, 0], t, True) is Verdict.STALE
    assert gate.offer(0, t - STALE_NS, [0, 0, 0], t, True) is Verdict.IGNORED   # old, not bad
    # before the start nothing is judged by stamp
    assert gate.offer(0, t + 1, [0, 0, 0], 0, False) is Verdict.IGNORED


def test_several_plants_wait_for_every_answer_and_a_second_answer_is_ignored():
    gate = LockstepGate(3, resend_timeout_ns=100 * MS)
    assert gate.offer(1, T, [1, 1, 1], T, True) is Verdict.HELD
    assert gate.offer(1, T, [9, 9, 9], T, True) is Verdict.IGNORED    # the first answer stands
    assert gate.waiting() == [0, 2]
    with pytest.raises(RuntimeError):
        gate.take()
    assert gate.offer(2, T, [2, 2, 2], T, True) is Verdict.HELD
    assert gate.offer(0, T, [0, 0, 0], T, True) is Verdict.COMPLETE
    assert [u[0] for u in gate.take()] == [0.0, 1.0, 2.0]


def test_resend_is_due_after_the_timeout_to_the_plants_still_waiting():
    gate = LockstepGate(2, resend_timeout_ns=100 * MS)
    gate.sent(1_000 * MS)
    assert gate.resend_due(1_000 * MS + 100 * MS - 1) is None
    gate.offer(0, T, [0, 0, 0], T, True)
    assert gate.resend_due(1_100 * MS) == [1]
    assert gate.resend_due(1_150 * MS) is None          # the resend restarts the timeout
    assert gate.resend_due(1_200 * MS) == [1]
    gate.sent(1_250 * MS)                               # a new instant was published
    assert gate.resend_due(1_300 * MS) is None
