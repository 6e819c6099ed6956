"""``softloop train rom-mpc``: its options and its handler (dataset -> ERA / DMDc model -> ROM-MPC
artifact, :func:`host.codegen.rom_artifact.train_rom`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from host.jsonout import dumps as json_dumps
from host.codegen.header import INFTY
from host.codegen.rom_artifact import ROM_DEFAULTS, train_rom
from host.learn.errors import ModelError

__all__ = ["add_train_rom_args", "cmd_train_rom"]


def _floats(text, name):
    if text is None:
        return None
    if isinstance(text, (int, float)):
        return float(text)
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ModelError(f"--{name} takes a number or comma-separated numbers (one per channel), got {text!r}") from None
    return vals[0] if len(vals) == 1 else vals


def _add(parser, flag, **kw):
    """Add an option unless the parser (e.g. the train subcommand, shared with deepc) has it already."""
    if flag in parser._option_string_actions:  # noqa: SLF001 - argparse has no public query
        return
    parser.add_argument(flag, **kw)


def add_train_rom_args(subparser: argparse.ArgumentParser) -> None:
    """The options of ``softloop train rom-mpc`` on ``subparser``. Options the parser already has (the
    train subcommand's --dataset, --out, --json, --r, --horizon, --u-max, --du-max, --outputs) are
    left as they are and read by :func:`cmd_train_rom` under the same names (their defaults then are
    the parser's: pass --horizon and --r explicitly)."""
    _add(subparser, "--dataset", required=True, help="a .npz dataset (softloop collect) or the soft arm's .mat")
    _add(subparser, "--out", required=True, metavar="FILE", help="model artifact to write (.npz)")
    _add(subparser, "--json", action="store_true", help="print a JSON summary")
    _add(subparser, "--method", dest="rom_method", choices=["era", "dmdc"], default="era",
         help="rom-mpc: the model fitted on the training trials (default era)")
    _add(subparser, "--r", type=int, default=None, help="rom-mpc: model order r (default 6)")
    _add(subparser, "--horizon", type=int, default=ROM_DEFAULTS["horizon"],
         help=f"prediction horizon N in samples (rom-mpc default {ROM_DEFAULTS['horizon']})")
    _add(subparser, "--wy", default="1", help="rom-mpc: output weight Wy, one value or one per output (default 1)")
    _add(subparser, "--wu", default="0", help="rom-mpc: input weight Wu, one value or one per input (default 0)")
    _add(subparser, "--wdu", default="0", help="rom-mpc: input-rate weight Wdu (default 0)")
    _add(subparser, "--u-max", default=None, help="bound on |u - u_op| per input (rom-mpc default: none)")
    _add(subparser, "--du-max", default=None, help="rate limit |u(k) - u(k-1)| per step (default: none)")
    _add(subparser, "--pairs", default=None, help="rom-mpc: antagonistic input pairs a:b (u_b = -u_a), e.g. 0:1,2:3")
    _add(subparser, "--outputs", default=None, help="comma-separated output names or indices (default: all)")
    _add(subparser, "--observer-poles", default=None,
         help="rom-mpc: observer poles (n real values, |p| < 1; default: the steady-state Kalman gain)")
    _add(subparser, "--kalman-q", type=float, default=None, help="rom-mpc: Kalman process noise q (Q = q I; default 1)")
    _add(subparser, "--kalman-r", type=float, default=None,
         help="rom-mpc: Kalman measurement noise r (R = r I; default 1)")
    _add(subparser, "--cost-scale", default="auto",
         help="rom-mpc: factor on the cost (default auto: H's mean diagonal near 1)")


def cmd_train_rom(args) -> int:
    """``softloop train rom-mpc``: dataset -> model -> ROM-MPC artifact (args from add_train_rom_args)."""
    from host.learn.datasets import load_dataset
    from host.learn.model import save_artifact

    ds = load_dataset(args.dataset)
    r = getattr(args, "r", None)
    outputs = getattr(args, "outputs", None)
    outputs = [o for o in outputs.split(",") if o.strip()] if outputs else None
    poles = getattr(args, "observer_poles", None)
    cs = getattr(args, "cost_scale", "auto")
    art, _ = train_rom(ds, method=getattr(args, "rom_method", "era"), r=ROM_DEFAULTS["r"] if r is None else r,
                       horizon=args.horizon, outputs=outputs,
                       Wy=_floats(getattr(args, "wy", 1.0), "wy"), Wu=_floats(getattr(args, "wu", 0.0), "wu"),
                       Wdu=_floats(getattr(args, "wdu", 0.0), "wdu"),
                       u_max=INFTY if getattr(args, "u_max", None) is None else _floats(args.u_max, "u-max"),
                       du_max=_floats(getattr(args, "du_max", None), "du-max"),
                       pairs=getattr(args, "pairs", None),
                       observer_poles=None if poles is None else np.atleast_1d(_floats(poles, "observer-poles")),
                       kalman_Q=getattr(args, "kalman_q", None), kalman_R=getattr(args, "kalman_r", None),
                       cost_scale="auto" if cs in (None, "auto") else _floats(cs, "cost-scale"))
    from host.fileio import write_results

    out = Path(args.out)
    path = write_results(out.parent, {out.name: lambda p: save_artifact(art, p)}, "model")[out.name]
    meta = art["meta"]
    info = {"model": str(path), "kind": "rom_mpc", "dataset": str(args.dataset), "hash": meta["hash"],
            **{k: meta[k] for k in ("nu", "nu_phys", "ny", "nx", "horizon", "qp_n", "qp_m")},
            "method": meta["method"], "outputs": meta["output_names"], "units": meta["units"],
            "settings": meta["settings"], "eig_H": meta["eig_H"], "cond_H": meta["cond_H"],
            "observer_spectral_radius": meta["observer_spectral_radius"],
            "model_spectral_radius": meta["model_spectral_radius"]}
    if getattr(args, "json", False):
        print(json_dumps(info))
    else:
        print(f"wrote {path}: ROM-MPC on {meta['method']} (n {meta['nx']}, {meta['nu_phys']} inputs, "
              f"{meta['nu']} independent, outputs {meta['output_names']}), N {meta['horizon']}; QP {meta['qp_n']} "
              f"variables, {meta['qp_m']} rate rows; H eigenvalues {meta['eig_H'][0]:.3g} .. {meta['eig_H'][1]:.3g}; "
              f"observer spectral radius {meta['observer_spectral_radius']:.3g}; hash {meta['hash']}")
    return 0

