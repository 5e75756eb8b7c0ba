"""`crazyflock export models/stgnn_l3 --out models/stgnn_l3.onnx` -- a trained model to ONNX.

Writes the per-drone policy (see `crazyflock.learn.export`), checks it with onnx.checker, checks
the graph against torch on random inputs, loads it back exactly as the ground station will, and
prints one line. `--all DIR` re-exports every model folder in DIR to DIR/<name>.onnx.
Needs the train extra (torch, onnx, onnxscript); torch is imported only inside `run`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from crazyflock.comm import fits_p2p, message_bytes
from crazyflock.errors import UserError
from crazyflock.policy import PRECISIONS


def add_arguments(parser):
    parser.add_argument("model", nargs="?", help="a model folder written by `crazyflock train`")
    parser.add_argument("--out", help="the .onnx file to write (default: <model>.onnx)")
    parser.add_argument("--all", metavar="DIR",
                        help="export every model folder in DIR (e.g. models) to DIR/<name>.onnx")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--precision", choices=tuple(PRECISIONS), default="float32",
                        help="the graph's floats (default float32, as on board; float64 to check "
                             "the deployed path against torch in closed loop)")
    parser.add_argument("--tolerance", type=float, default=1e-4,
                        help="largest |u_onnx - u_torch| accepted by the export checks (default 1e-4)")


def _folders(root: Path) -> list[Path]:
    if not root.is_dir():
        raise UserError(f"{root}: not a directory")
    found = sorted(p for p in root.iterdir() if (p / "metadata.json").is_file())
    if not found:
        raise UserError(f"{root}: no model folders (folders with metadata.json) in it")
    return found


def run(args) -> int:
    if not args.tolerance > 0:
        raise UserError(f"--tolerance: expected > 0, got {args.tolerance}")
    if (args.model is None) == (args.all is None):
        raise UserError("give a model folder, or --all DIR (not both)")
    if args.all is not None:
        if args.out:
            raise UserError("--out: not with --all (each model goes to DIR/<name>.onnx)")
        jobs = [(f, f.with_suffix(".onnx")) for f in _folders(Path(args.all))]
    else:
        folder = Path(args.model)
        if not folder.exists():
            raise UserError(f"{folder}: no such model folder")
        out = Path(args.out) if args.out else folder.with_name(folder.name + ".onnx")
        if out.suffix != ".onnx":
            raise UserError(f"--out: {out}: expected a file name ending in .onnx")
        jobs = [(folder, out)]
    try:
        from crazyflock.learn.export import export_folder
    except ImportError as exc:  # torch / onnx / onnxscript missing
        raise UserError(f"export needs the train extra (pip install 'crazyflock[train]'): "
                        f"{exc}") from None
    failed = []
    for folder, out in jobs:
        try:
            report = export_folder(folder, out, tolerance=args.tolerance,
                                   precision=args.precision)
        except UserError as exc:
            if len(jobs) == 1:
                raise
            failed.append(folder.name)   # --all: report it, export the others
            print(f"crazyflock export: error: {exc}", file=sys.stderr)
            continue
        if args.json:
            print(json.dumps(report, sort_keys=True))
        else:
            s = report["message_dim"]
            fits = [k for k in ("fp32", "fp16") if fits_p2p(s, k)]
            print(f"{folder} -> {out}: {report['kind']} L={report['L']} {report['precision']}, "
                  f"{report['bytes']} bytes, "
                  f"message {s} floats = {message_bytes(s, 'fp32')} B fp32 / "
                  f"{message_bytes(s, 'fp16')} B fp16 (one 60-byte P2P "
                  f"packet: {', '.join(fits) if fits else 'neither'}), memory {report['memory_dim']}, "
                  f"max |onnx - torch| = {report['max_abs_err_random_inputs']:.2e} (random "
                  f"inputs), {report['max_abs_err_trajectory']:.2e} (p99 "
                  f"{report['p99_abs_err_trajectory']:.1e}, max |u| {report['max_abs_u']:.3g}; "
                  f"per-drone path vs batched "
                  f"model, {report['trajectory_ticks']}-tick N={report['trajectory_n']} "
                  f"expert flight); fp16 messages change u by <= "
                  f"{report['max_abs_du_fp16_messages']:.2e} (u rms {report['u_rms']:.3g})")
    if failed:
        raise UserError(f"{len(failed)} of {len(jobs)} models not exported: {', '.join(failed)}")
    return 0
