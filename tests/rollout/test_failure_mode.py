"""grounder.rollout.failure_mode: why an episode failed, from the result's flags."""

from __future__ import annotations

from grounder.rollout import FAILURE_MODES, failure_mode


class _R:
    def __init__(self, **kw):
        self.__dict__.update({"success": False, "on_wrong_target_any": False,
                              "grasped_wrong_object": False, "grasped_any": True, **kw})


def test_failure_classification():
    assert failure_mode(_R(success=True)) is None
    assert failure_mode(_R(on_wrong_target_any=True)) == "wrong_target"
    assert failure_mode(_R(grasped_wrong_object=True)) == "wrong_object"
    assert failure_mode(_R(grasped_any=False)) == "grasp_failed"
    assert failure_mode(_R()) == "timed_out"
    assert set(FAILURE_MODES) == {"wrong_target", "wrong_object", "grasp_failed", "timed_out"}
