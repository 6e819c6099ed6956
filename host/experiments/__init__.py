"""One module per paper experiment (``softloop experiment NAME``): each builds its rigs on the
loop, trains with :mod:`host.learn`, controls with :mod:`host.control` and writes its table."""
