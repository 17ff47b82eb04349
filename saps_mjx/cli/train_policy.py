"""``saps-mjx train-policy``: behaviour-clone the learned stand-in."""

from __future__ import annotations

import os
import sys

from saps_mjx.cli.common import (
    CLIError,
    add_seed_option,
    int_in,
)

NAME = "train-policy"


def add_parser(sub) -> None:
    p = sub.add_parser("train-policy", help="behaviour-clone the learned policy stand-in from expert demos",
                       description="Collect expert demos in the training layout and fit the chunked MLP "
                                   "policy; writes saps_mjx/weights/SCENE_bc.msgpack (or --out).")
    p.add_argument("--scene", default="pick")
    p.add_argument("--demos", type=int_in(1), help="demonstration episodes (default: the scene's, "
                                                   "saps_mjx.analyses.training.SCENE_DEFAULTS)")
    p.add_argument("--steps", type=int_in(1), help="optimiser steps (default: the scene's)")
    add_seed_option(p, default=0)
    p.add_argument("--out", help="weights file to write (default: the shipped one)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the weights file --out (or the shipped one) holds (default: refuse, before training)")


def weights_out(path: str) -> str:
    """Where train-policy may write its weights, checked before training: a file (not a folder) in a
    writable folder; as an absolute path, so a bare file name means the current folder."""
    from saps_mjx.io.files import check_writable_dir

    out = os.path.abspath(path)
    if os.path.isdir(out):
        raise CLIError(f"--out: {path} is a folder; give the weights file to write (e.g. {path}/pick_bc.msgpack)")
    check_writable_dir(os.path.dirname(out))
    return out


def run(args, argv) -> int:
    from saps_mjx.analyses import training
    from saps_mjx.policies.learned import save_bundle, weights_path
    from saps_mjx.scenes import SCENES

    SCENES.check(args.scene)
    out = weights_out(args.out or weights_path(args.scene))
    if os.path.exists(out) and not args.overwrite:
        raise CLIError(f"--out: {out} holds weights already; pass --overwrite to replace them, or name another file")
    bundle = training.train(training.default_config(args.scene, demos=args.demos, steps=args.steps, seed=args.seed),
                            log=lambda m: print(m, file=sys.stderr))
    save_bundle(out, bundle)
    print(f"wrote {out} (final loss {bundle['final_loss']:.4f})")
    return 0
