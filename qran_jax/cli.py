"""The ``qran`` command line.

Bad input ends with one line on stderr naming the problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from qran_jax import __version__


class UsageError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def _demo_ran(args: argparse.Namespace) -> int:
    """Fits a 1-D function with a RAN and prints the neuron count and the error."""
    import jax
    import numpy as np

    from qran_jax import ran

    config = ran.RANConfig(
        capacity=256, input_dim=1, eta0=0.05, tau=args.samples / 4, d_max=0.5, d_min=0.02,
        err_threshold=0.05, basis=args.basis,
    )
    rng = np.random.default_rng(args.seed)
    xs = rng.uniform(0.0, 1.0, (args.samples, 1))
    ys = np.sin(2 * np.pi * xs[:, 0]) + 0.5 * np.cos(5 * np.pi * xs[:, 0])
    state, info = jax.jit(lambda a, b: ran.fit(config, a, b, epochs=args.epochs))(xs, ys)
    grid = np.linspace(0.0, 1.0, 501)[:, None]
    truth = np.sin(2 * np.pi * grid[:, 0]) + 0.5 * np.cos(5 * np.pi * grid[:, 0])
    pred = np.asarray(ran.predict_batch(config, state, grid))
    nrmse = float(np.sqrt(np.mean((pred - truth) ** 2)) / np.std(truth))
    print(f"RAN demo: f(x) = sin(2 pi x) + 0.5 cos(5 pi x), {args.samples} samples x {args.epochs} epochs")
    print(f"  basis      {config.basis}")
    print(f"  neurons    {int(state.count)} of capacity {config.capacity}")
    print(f"  inserted   {int(info.inserted.sum())} over {int(state.n_updates)} updates")
    print(f"  NRMSE      {nrmse:.4f} (RMS error / std of f on a 501-point grid)")
    return 0


def _run(args: argparse.Namespace) -> int:
    """Runs an experiment config and writes config.json, metrics.npz and summary.json."""
    import json
    from pathlib import Path

    import jax

    from qran_jax import config as cfg_mod
    from qran_jax import engine, results, sharding

    sharding.maybe_initialize_distributed()

    overrides = list(args.set or [])
    if args.seeds is not None:
        overrides.append(f"experiment.seeds={args.seeds}")
    config = cfg_mod.load(args.config, overrides)
    out = Path(args.out) if args.out else Path("runs") / config.experiment.name
    if out.exists() and not args.force:
        raise UsageError(f"output directory {out} exists; pass --force to replace it")
    res = engine.run(config, progress=not args.quiet)
    if jax.process_index() != 0:  # every host computed the gathered results; one writes them
        return 0
    summary = results.write_run(out, config.to_dict(), res, force=args.force,
                                extra={"versions": _versions()})
    print(results.console_table(summary))
    print(f"wrote {out}/config.json, metrics.npz, summary.json")
    if args.json:
        print(json.dumps(summary))
    return _report_divergence(summary, out)


def _report_divergence(summary: list[dict], out) -> int:
    """Exit status 3 with one line if any seed's Q-values became non-finite, else 0."""
    bad = [(c["condition"], c["train"].get("diverged_fraction") or 0.0) for c in summary]
    bad = [(c, f) for c, f in bad if f > 0]
    if not bad:
        return 0
    where = ", ".join(f"condition {c}: {100 * f:.0f}% of seeds" for c, f in bad)
    print(f"qran: error: Q-values became non-finite during training ({where}); the results are "
          f"in {out}, with train_diverged marking those seeds", file=sys.stderr)
    return 3


def _versions() -> dict[str, str]:
    import jax
    import mujoco

    return {"qran_jax": __version__, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "backend": jax.default_backend(), "devices": str(jax.device_count())}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qran", description="Q-RAN docking experiments in JAX (see README.md)."
    )
    parser.add_argument("--version", action="version", version=f"qran_jax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser("run", help="train and evaluate Q-RAN as a TOML config says")
    run.add_argument("config", help="path to a TOML config (see configs/)")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one config value (repeatable), e.g. --set ran.eta0=0.1")
    run.add_argument("--seeds", type=int, help="shorthand for --set experiment.seeds=N")
    run.add_argument("--out", help="output directory (default runs/<experiment.name>)")
    run.add_argument("--force", action="store_true", help="replace an existing output directory")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.add_argument("--json", action="store_true", help="also print summary.json to stdout")
    run.set_defaults(func=_run)

    demo = sub.add_parser("demo", help="small self-contained demonstrations")
    demo_sub = demo.add_subparsers(dest="demo", metavar="DEMO", required=True)
    demo_ran = demo_sub.add_parser("ran", help="fit a 1-D function with a growing RAN")
    demo_ran.add_argument("--samples", type=int, default=2000)
    demo_ran.add_argument("--epochs", type=int, default=3)
    demo_ran.add_argument("--basis", choices=("gaussian", "quadratic"), default="gaussian")
    demo_ran.add_argument("--seed", type=int, default=0)
    demo_ran.set_defaults(func=_demo_ran)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qran`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from qran_jax.config import ConfigError

    try:
        return args.func(args)
    except (UsageError, ConfigError, FileNotFoundError, FileExistsError) as err:
        print(f"qran: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
