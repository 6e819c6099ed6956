"""The firmware as the host sees it: the link (heartbeats, parameters, model check, lockstep
ticks, telemetry), the ``fw_emu`` launcher and flashing a model header into a board image."""
