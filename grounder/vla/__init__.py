"""Frozen-VLA backends: the VLA protocol, MiniVLA, OpenVLA, pi0 and remote."""
