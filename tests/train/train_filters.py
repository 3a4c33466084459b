"""A candidate filter for the trainer tests: every candidate shares candidate 0's rollouts."""


def share_with_first(vla):
    """Factory called as ``factory(vla)`` by the trainer."""

    def candidate_filter(first_frame, commands):
        return [None] + [0] * (len(commands) - 1)

    return candidate_filter
