"""A candidate filter for the trainer tests: every candidate shares candidate 0's rollouts."""


def share_with_first(vla):
    """Factory called as ``factory(vla)`` by the trainer."""

    def candidate_filter(first_frame, commands):
        return [None] + [0] * (len(commands) - 1)

    return candidate_filter


class ShareWithFirstOnTwoStarts:
    """Asks for the episode's ``pick`` and ``grasped`` first frames; fails unless the
    trainer passes both, different, stacked; then shares like :func:`share_with_first`."""

    starts = ("pick", "grasped")

    def __init__(self, vla):
        self.calls = 0

    def __call__(self, frames, commands):
        import numpy as np

        frames = np.asarray(frames)
        if frames.ndim != 4 or len(frames) != 2 or np.array_equal(frames[0], frames[1]):
            raise AssertionError(f"expected two different start frames, got {frames.shape}")
        self.calls += 1
        return [None] + [0] * (len(commands) - 1)
