"""Sweeps: many complete runs or fits, each a point of a grid or a random search, on Ray.

:mod:`host.sweep.engine` runs a list of points (``run_points``: a Ray task per point, each in
its own folder, failed points retried, finished points kept across an interrupted sweep);
:mod:`host.sweep.points` names the point functions (``POINTS``); :mod:`host.sweep.spec` reads
a sweep's TOML spec into points; :mod:`host.sweep.targets` holds the point functions this
package ships (a closed-loop run, one DeePC-table seed, one ROM-sweep fit).
"""
