"""``softloop evaluate``, ``train`` (deepc, rom-mpc, visuo), ``codegen`` and ``flash``."""

from __future__ import annotations

from host.errors import SoftLoopError
from host.jsonout import dumps as json_dumps
from host.commands.common import DEFAULT_OUT, parse_floats, parse_options, results_table, load_model

__all__ = ["cmd_evaluate", "cmd_train", "cmd_train_visuo", "cmd_codegen", "cmd_flash"]


def cmd_evaluate(args) -> int:
    from host.learn import METHODS, fit
    from host.learn.datasets import load_dataset
    from host.learn.evaluate import evaluate
    from host.learn.model import save_artifact

    horizons = None
    if args.horizons:
        try:
            horizons = [int(h) for h in args.horizons.split(",")]
        except ValueError:
            raise SoftLoopError(f"--horizons takes comma-separated step counts, got {args.horizons!r}") from None
        if min(horizons) < 1:
            raise SoftLoopError(f"--horizons takes step counts >= 1, got {args.horizons!r}")
    if args.save_model:
        from host.fileio import check_target

        check_target(args.save_model)
    ds = load_dataset(args.dataset)
    methods = list(METHODS) if args.method == "all" else [args.method]
    opts = parse_options(args.option)
    results = []
    for m in methods:
        model = fit(m, ds, **(opts if args.method != "all" else {}))
        res = evaluate(model, ds, horizons=horizons, stride=args.stride)
        res["state_source"] = model.meta.get("state_source", model.state_kind)
        results.append(res)
        if args.save_model:
            save_artifact(model.to_artifact(), args.save_model)
        if not args.json:
            print(results_table(res) + "\n")
    if args.json:
        print(json_dumps(results[0] if len(results) == 1 else results))
    return 0


def cmd_train(args) -> int:
    from host.codegen.deepc_artifact import train_deepc
    from host.learn.datasets import load_dataset
    from host.learn.model import save_artifact

    if getattr(args, "offset_free", False) and args.method != "deepc":
        raise SoftLoopError(f"--offset-free is an option of train deepc, not of train {args.method}")
    if args.method == "visuo":
        return cmd_train_visuo(args)
    if args.out is None:
        raise SoftLoopError(f"train {args.method} needs --out FILE (the model artifact to write)")
    from host.fileio import check_target, write_results

    if args.out.suffix != ".npz":
        raise SoftLoopError(f"model artifacts end in .npz (got --out {args.out})")
    check_target(args.out)
    if args.method == "rom-mpc":
        from host.commands.train_rom import cmd_train_rom

        return cmd_train_rom(args)
    if args.method != "deepc":  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown training method {args.method}")
    ds = load_dataset(args.dataset)
    r = "auto" if args.r is None else args.r
    outputs = [o for o in args.outputs.split(",") if o.strip()] if args.outputs else None
    art, ctl = train_deepc(ds, T_ini=args.t_ini, N=args.horizon, r=r, lambda_y=args.lambda_y,
                           lambda_g=args.lambda_g, Q=parse_floats(args.q, "q"), R=parse_floats(args.r_weight, "r-weight"),
                           u_min=parse_floats(args.u_min, "u-min"), u_max=parse_floats(args.u_max, "u-max"),
                           du_max=parse_floats(args.du_max, "du-max"), outputs=outputs, n=args.n,
                           truncate=args.truncate, incremental=args.offset_free)
    if getattr(args, "static_curve", None) is not None:
        from host.commands.static_curve import read_static_curve
        from host.control.reference import with_static_curve

        if "workspace" not in art["meta"]:
            raise SoftLoopError("--static-curve needs a one-input arm with x and z outputs (the sine reference's "
                                "workspace); this model has none")
        # the reference's x = f(z) from the settled curve (not part of the model's hash: the same
        # model tracks whichever reference it is given)
        art["meta"]["workspace"] = with_static_curve(art["meta"]["workspace"], read_static_curve(args.static_curve))
    path = write_results(args.out.parent, {args.out.name: lambda p: save_artifact(art, p)}, "model")[args.out.name]
    meta = art["meta"]
    info = {"model": str(path), "kind": "deepc", "dataset": str(args.dataset), "hash": meta["hash"],
            "nu": meta["nu"], "ny": meta["ny"], "t_ini": meta["t_ini"], "horizon": meta["horizon"],
            "qp_n": meta["qp_n"], "qp_m": meta["qp_m"], "columns": meta["columns"],
            "hankel_columns": meta["hankel_columns"], "train_trials": meta["train_trials"],
            "outputs": meta["output_names"], "units": meta["units"], "settings": meta["settings"],
            "eig_H": meta["eig_H"], "cond_H": meta["cond_H"],
            "reference_curve": "static" if "curve" in meta.get("workspace", {}) else "cubic fit"}
    if args.json:
        print(json_dumps(info))
    else:
        st = meta["settings"]
        red = f"r {st['r']}" if st["r"] else (f"truncated to {st['truncate']}" if st.get("truncate")
                                              else "no SVD reduction")
        print(f"wrote {path}: {'offset-free ' if st.get('incremental') else ''}DeePC from {meta['train_trials']} training trials ({meta['hankel_columns']} Hankel "
              f"columns, {red}), T_ini {meta['t_ini']}, N {meta['horizon']}, outputs {meta['output_names']}; "
              f"QP {meta['qp_n']} variables, {meta['qp_m']} rate rows; H eigenvalues "
              f"{meta['eig_H'][0]:.3g} .. {meta['eig_H'][1]:.3g}; hash {meta['hash']}")
    return 0


def cmd_train_visuo(args) -> int:
    from host.learn.datasets import load_dataset
    from host.learn.visuo import VisuoConfig, train_visuo

    cfg = VisuoConfig.tiny() if args.tiny else VisuoConfig.default()
    kw = {"seed": args.seed, "device": args.device}
    if args.image_size is not None:
        kw["image_size"] = args.image_size
    if args.epochs is not None:
        kw["epochs"] = args.epochs
    if args.time_limit is not None:
        kw["time_limit_s"] = args.time_limit
    cfg = cfg.replace(**kw)
    out = args.out or DEFAULT_OUT / "visuo"
    from host.fileio import check_writable

    check_writable(out)  # before the training, not after it
    from host.learn.devices import device_name
    from host.learn.visuo import resolve_device

    dev = resolve_device(cfg.device)  # a GPU asked for where there is none: refused before the data load
    if not args.json:
        print(f"training on {device_name(dev)} (--device {cfg.device})", flush=True)
    ds = load_dataset(args.dataset)
    res = train_visuo(ds, cfg, out_dir=out, resume=args.resume, progress=not args.no_progress)
    info = {"model": str(res.paths["model"]), "checkpoint": str(res.paths["checkpoint"]),
            "history": str(res.paths["history"]), "frames_png": str(res.paths["frames"]),
            "epochs": len(res.history), "val_mse": res.val_mse, "train_mse": res.history[-1]["train_mse"],
            "baseline_mean_image_mse": res.baseline_mean_image_mse, "image_size": cfg.image_size,
            "seconds": sum(h["seconds"] for h in res.history), "device": res.device,
            "device_name": res.device_name}
    if args.json:
        print(json_dumps(info))
        return 0
    print("| epoch | train MSE | val MSE | s |\n|---|---|---|---|")
    for h in res.history:
        print(f"| {h['epoch']} | {h['train_mse']:.5f} | {h['val_mse']:.5f} | {h['seconds']:.1f} |")
    print(f"validation MSE {res.val_mse:.5f} (the paper's satisfactory threshold 0.05; the mean image of the "
          f"training frames scores {res.baseline_mean_image_mse:.5f})")
    for k in ("model", "frames_png", "history"):
        print(f"{k}: {info[k]}")
    return 0


def cmd_codegen(args) -> int:
    from host.codegen.header import write_header

    art = load_model(args.model)
    name = args.name or args.out.stem
    summary = write_header(art, args.out, source=args.model.name, name=name)
    summary["model"] = str(args.model)
    summary["name"] = name
    if args.json:
        print(json_dumps(summary))
    else:
        d = summary["dims"]
        print(f"wrote {args.out}: {summary['kind']} model {name}, hash {summary['hash']}, NU {d['nu']}, NY {d['ny']}, "
              f"T_ini {d['t_ini']}, N {d['horizon']}, QP {d['qp_n']} x {d['qp_n']}, {d['qp_m']} rate rows")
        for k, b in summary["bytes"].items():
            print(f"  {k}: {b} bytes")
        print(f"  total: {summary['total_bytes']} bytes of float32 arrays")
    return 0


def cmd_flash(args) -> int:
    from host.target.flash import flash, format_summary

    summary = flash(args.target, args.header, build_dir=args.build_dir,
                    log=None if args.json else (lambda s: print(s, flush=True)))
    if args.json:
        print(json_dumps(summary))
    else:
        print(format_summary(summary))
    return 0
