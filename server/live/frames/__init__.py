"""The worker's per-frame path, from a received sample frame to the estimate it publishes.

:mod:`~server.live.frames.intake` receives and joins frames,
:mod:`~server.live.frames.sequence` tracks gaps and restarts,
:mod:`~server.live.frames.pipeline` runs one robot's estimator over them (its compiled step
is :mod:`~server.live.frames.frame_path` and :mod:`~server.live.frames.fused`, the
intervals :mod:`~server.live.frames.intervals_adapter`), and beside it
:mod:`~server.live.frames.alerts` (safety limits that do not flap),
:mod:`~server.live.frames.controller_watch` (phases and controller alerts),
:mod:`~server.live.frames.profile_watch` (a robot that drifts from its profile) and
:mod:`~server.live.frames.online_id` (identification while the robot runs).
"""
