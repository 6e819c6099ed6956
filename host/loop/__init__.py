"""One loop: a :class:`~host.loop.session.Session` steps a plant (the simulator, or a real
robot) and a target (the firmware) together; programs, the recorder and data collection."""
