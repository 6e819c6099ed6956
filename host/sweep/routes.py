"""The experiments that run their points through the sweep engine.

- :func:`deepc_table_seeds`: ``softloop experiment deepc-table --seeds A,B,...`` -- each seed a
  point (target ``deepc-table``, folder ``OUT/seed_N`` as before), then the same
  ``deepc_table_seeds.md`` / ``.json`` (:func:`host.experiments.deepc_table.write_seeds_summary`);
- :func:`rom_sweep_points`: ``softloop experiment rom-sweep`` -- each fit (method x rank, method x
  data fraction) a point (target ``rom-sweep``, folders ``OUT/points/r<r>-<method>`` and
  ``frac<f>-<method>``), gathered into :func:`host.learn.sweep.rom_sweep`'s result.

Both run on a local Ray instance (``num_cpus``), or on the cluster at ``address`` (default
``$RAY_ADDRESS`` where that is set: :func:`host.sweep.engine.run_points`), and resume: a rerun
into the same folder keeps the points it finished (a seed's ``done.json``; a fit's, keyed by the
dataset's SHA-256); ``resume=False`` runs them all again.
"""

from __future__ import annotations

from pathlib import Path

from host.sweep.engine import run_points
from host.sweep.errors import SweepError

__all__ = ["deepc_table_seeds", "rom_sweep_points"]


def _failed(res: dict, what: str) -> None:
    bad = [r for r in res["rows"] if r["status"] != "done"]
    if bad:
        r = bad[0]
        raise SweepError(f"{len(bad)} of {len(res['rows'])} {what} failed; {r['name']}: {r['error']} "
                         f"(traceback in {Path(r['dir']) / 'error.txt'}; rerun to retry them, the others are kept)")


def deepc_table_seeds(out_dir, seeds, quick: bool = False, link: str = "serial-socket", progress: bool = True,
                      address: str | None = None, num_cpus: int | None = None, resume: bool = True) -> dict:
    """The DeePC comparison once per seed, each seed a point of a sweep (in parallel where Ray
    has the CPUs), then the seeds' summary as :func:`host.experiments.deepc_table.run_deepc_table_seeds`
    writes it (same files, same result)."""
    from host.experiments.deepc_table import check_seeds, write_seeds_summary

    seeds = check_seeds(seeds)
    out = Path(out_dir)
    points = [{"seed": sd, "quick": bool(quick), "link": link} for sd in seeds]
    res = run_points("deepc-table", points, out, address=address, progress=progress, num_cpus=num_cpus,
                     names=[f"seed_{sd}" for sd in seeds], resume=resume)
    _failed(res, "seeds")
    return write_seeds_summary(out, [(sd, r["metrics"]) for sd, r in zip(seeds, res["rows"])])


def rom_sweep_points(dataset, ranks, fractions, out_dir, fraction_rank: int = 6, horizon: int | None = None,
                     stride: int = 5, progress: bool = True, address: str | None = None,
                     num_cpus: int | None = None, resume: bool = True) -> dict:
    """:func:`host.learn.sweep.rom_sweep` on the dataset file ``dataset``, each fit a point of a
    sweep in ``out_dir`` (its folder per fit); the same result."""
    from host.learn.datasets import load_dataset
    from host.learn.sweep import SWEEP_METHODS, assemble_sweep, horizon_steps, sweep_points
    from host.sweep.targets import file_sha256

    dataset = Path(dataset).absolute()
    ds = load_dataset(dataset)  # refused here (a damaged file) before Ray starts
    h = horizon_steps(ds, horizon)
    sha = file_sha256(dataset)
    pts, names = [], []
    for kind, v, m in sweep_points(ranks, fractions, SWEEP_METHODS):
        p = {"dataset": str(dataset), "dataset_sha256": sha, "method": m, "horizon": h, "stride": stride}
        if kind == "r":
            p["r"] = int(v)
            names.append(f"{len(names):03d}-r{v}-{m}")
        else:
            p.update(fraction=float(v), fraction_rank=int(fraction_rank))
            names.append(f"{len(names):03d}-frac{v:g}-{m}")
        pts.append(p)
    res = run_points("rom-sweep", pts, Path(out_dir), address=address, progress=progress, num_cpus=num_cpus,
                     names=names, resume=resume)
    _failed(res, "fits")
    return assemble_sweep(ranks, fractions, fraction_rank, SWEEP_METHODS, [r["metrics"] for r in res["rows"]],
                          h, h * ds.dt, ds.units.get("y", ""))
