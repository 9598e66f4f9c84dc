"""The dashboard's panels, one concern per module (the way viser's examples are written).

- ``estop``: the E-STOP and its release (own thread, straight on the bus), the status banner.
- ``scene``: the 3D view of the selected cell and *Pick a target* (cell, fruit, submit).
- ``plan``: *Plan awaiting approval* — the checks a plan must pass, its figures, the outcome
  band as the spread of predicted final poses, Approve / Reject.
- ``execution``: *Execution* (state, progress, Cancel) and the *Live MPC* charts, fed by the
  telemetry of the selected cell's shown job only.
- ``jobs``: *Jobs and workers* — liveliness, the job list, recordings, the activity log.
- ``meso``: playback of a meso-scale assembly plan.

Each panel builds its GUI from ``web.state.Shared`` (the state they share), registers the
actions it handles, and exposes ``render(...)`` for the consumer thread of ``web.dashboard``.
"""
