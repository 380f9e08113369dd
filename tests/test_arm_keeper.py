"""The arm tracker kept across correction jobs (``vsd.daemon.arm.ArmKeeper``): kept after a
converged job, forgotten where its state is known to be wrong."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from vsd.control.joint_play import JointPlayModel
from vsd.daemon.arm import ArmKeeper, landing_play, link_mark
from vsd.daemon.links.base import Counter, LinkStatus

DOFS = ("X", "Y", "Z")


def _play(half_width: float = 0.05) -> JointPlayModel:
    return JointPlayModel(DOFS, ("A1", "A2", "A3"), np.eye(3), np.full(3, half_width))


def _kept(keeper: ArmKeeper, play=None, position="default", mark=(0.0, 0.0)):
    return keeper.for_job(play or _play(), DOFS, position, mark)


def test_a_converged_job_leaves_the_arm_to_the_next_one():
    keeper = ArmKeeper()
    first = _kept(keeper)
    first.follow(0.0, [0.3, 0.3, 0.3])
    keeper.ended("correct", True, (0.0, 0.0))
    assert _kept(keeper) is first and first.started


def test_the_arm_is_forgotten_where_its_state_is_not_known():
    cases = {
        "a failed job": lambda k: k.ended("correct", False, (0.0, 0.0)),
        "a training": lambda k: k.ended("train", True, (0.0, 0.0)),
        "a re-teach": lambda k: k.ended("nominal", True, (0.0, 0.0)),
        "a link lost since": lambda k: k.ended("correct", True, (0.0, 1.0)),
    }
    for why, end in cases.items():
        keeper = ArmKeeper()
        first = _kept(keeper)
        end(keeper)
        again = _kept(keeper)
        assert again is not first and not again.started, why
    keeper = ArmKeeper()
    first = _kept(keeper)
    keeper.ended("correct", True, (0.0, 0.0))
    assert _kept(keeper, position="other") is not first  # another position
    assert _kept(keeper, play=_play(0.04)) is not first  # another model's play
    assert _kept(keeper, mark=(1.0, 0.0)) is not first  # the link process restarted


def test_no_play_or_a_play_of_other_dofs_steps_plainly():
    keeper = ArmKeeper()
    assert keeper.for_job(None, DOFS, "default", (0.0, 0.0)) is None
    other = JointPlayModel(("X", "Y"), ("A1", "A2"), np.eye(2), np.full(2, 0.05))
    assert keeper.for_job(other, DOFS, "default", (0.0, 0.0)) is None


def test_a_job_lands_through_the_models_play_at_the_configured_share():
    play = _play(0.04)
    model = SimpleNamespace(joint_play=play.record())
    landing = landing_play(model, SimpleNamespace(joint_play="auto", play_share=0.75))
    assert landing is not None and landing.joints == play.joints
    np.testing.assert_allclose(landing.half_width, 0.03)
    np.testing.assert_array_equal(landing.joint_map, play.joint_map)
    assert landing_play(model, SimpleNamespace(joint_play="off", play_share=0.75)) is None
    control = SimpleNamespace(joint_play="auto", play_share=1.0)
    assert landing_play(SimpleNamespace(joint_play={}), control) is None
    assert landing_play(SimpleNamespace(joint_play={"dofs": ["X"]}), control) is None


def test_the_links_mark_counts_restarts_and_lost_links():
    status = LinkStatus(
        kind="rsi-udp",
        up=True,
        restarts=2,
        counters=(Counter("rsi_links_lost", "", 3.0), Counter("rsi_telegrams", "", 9.0)),
    )
    assert link_mark(SimpleNamespace(status=lambda: status)) == (2.0, 3.0)
