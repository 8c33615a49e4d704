"""dipr_train: train the learned DIPR network on simulated, KITTI odometry or 3DMatch pairs.

dipr_train --preset kitti --data sim --epochs 4 --out runs/kitti_sim
dipr_train --preset kitti --data kitti /data/kitti_odometry --epochs 40 --device cuda
dipr_train --preset 3dmatch --data 3dmatch /data/3DMatch/data --metadata train.pkl --val-metadata val.pkl
torchrun --nproc_per_node 4 -m dipr_ros.tools.train ... (DistributedDataParallel, one GPU each)
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from ..core.config import PRESETS, config_field, dotted_to_nested, load_config, merge
from ..core.config_fields import field_default
from ..core.errors import DiprError
from ..core.overrides import parse_overrides
from ..core.pipeline import resolve_device

DATA_KINDS = ("sim", "kitti", "3dmatch")
DEFAULT_NETWORK = {"kitti": "kitti", "3dmatch": "3dmatch", "3dlomatch": "3dmatch"}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="dipr_train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--preset", choices=PRESETS, default="kitti", help="pipeline preset (pyramid, LGR, ...)")
    ap.add_argument(
        "--network",
        default=None,
        help="network preset (default: the pipeline preset's; e.g. kitti-small, geotransformer-kitti-small)",
    )
    ap.add_argument(
        "--data", nargs="+", required=True, metavar=("KIND", "PATH"), help="sim | kitti PATH | 3dmatch PATH"
    )
    ap.add_argument("--metadata", help="3DMatch training metadata pickle (Predator / GeoTransformer)")
    ap.add_argument("--val-metadata", help="3DMatch validation metadata pickle")
    ap.add_argument("--train-pairs", type=int, default=400, help="simulated training pairs")
    ap.add_argument(
        "--val-pairs",
        type=int,
        default=20,
        help="validation pairs (simulated: generated; real: the first N of the validation split)",
    )
    ap.add_argument("--epochs", type=int, default=None, help="epochs (default 40)")
    ap.add_argument("--steps-per-epoch", type=int, default=None, help="pairs per epoch (default: all)")
    ap.add_argument("--local-stages", type=int, default=None, help="local stages trained (default 1)")
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    device = config_field("pipeline.device")
    ap.add_argument("--device", default=field_default(device), choices=device.metadata["choices"])
    ap.add_argument("--threads", type=int, default=0, help="CPU threads (0 = torch default)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override: network.<key>, train.<key> or a pipeline key, e.g. "
        "network.encoder.shared_encoder=true, train.grad_clip=5",
    )
    ap.add_argument("--out", default="runs/train", help="output folder (checkpoints, train_log.jsonl)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--init", help="initialise the weights from this checkpoint")
    ap.add_argument("--export", help="write the best weights-only checkpoint here at the end")
    ap.add_argument("--export-half", action="store_true", help="store the exported parameters as float16")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def _split_overrides(items) -> tuple[dict, dict, dict]:
    """--set KEY=VALUE items -> (network.*, train.*, pipeline) dotted overrides."""
    parts: tuple[dict, dict, dict] = ({}, {}, {})
    for key, value in parse_overrides(items, "--set").items():
        for i, prefix in enumerate(("network.", "train.")):
            if key.startswith(prefix):
                parts[i][key[len(prefix) :]] = value
                break
        else:
            parts[2][key] = value
    return parts


def load_data(args, cfg):
    """(train set, validation set) of the --data choice."""
    from ..network import datasets as ds

    kind, paths = args.data[0], args.data[1:]
    if kind not in DATA_KINDS:
        raise DiprError(f"--data {kind}: expected one of {list(DATA_KINDS)}")
    if kind == "sim":
        if paths:
            raise DiprError("--data sim takes no PATH (the scenes are generated)")
        sim_kind = "lidar" if cfg.benchmark in ("KITTI", "LiDAR") else "rgbd"
        kw = dict(baseline=(1.0, 12.0), max_yaw_deg=90.0) if sim_kind == "lidar" else dict(overlap=(0.1, 0.8))
        train = ds.SimulatedPairs(sim_kind, args.train_pairs, seed=1000 + args.seed, **kw)
        val = (
            ds.SimulatedPairs(sim_kind, args.val_pairs, seed=9000 + args.seed, **kw) if args.val_pairs else []
        )
        return train, val
    if len(paths) != 1:
        raise DiprError(f"--data {kind} PATH: expected one dataset folder")
    root = Path(paths[0])
    if kind == "kitti":
        train = ds.KittiOdometryPairs(root, ds.KITTI_TRAIN)
        try:
            val = ds.KittiOdometryPairs(root, ds.KITTI_VAL)
        except ds.DatasetError:
            val = []
    else:
        train = ds.ThreeDMatchPairs(root, args.metadata)
        val = ds.ThreeDMatchPairs(root, args.val_metadata) if args.val_metadata else []
    if args.val_pairs and len(val) > args.val_pairs:
        val = [val[i] for i in range(args.val_pairs)]
    return train, val


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    from ..network import checkpoint as ckpt
    from ..network.config import NetworkConfig, network_preset, pipeline_overrides
    from ..network.datasets import augmentation_for
    from ..network.model import DIPRNetwork, parameter_count
    from ..network.train import TrainConfig, Trainer, export_weights, set_threads

    try:
        net_ov, train_ov, pipe_ov = _split_overrides(args.set)
        net_name = args.network or DEFAULT_NETWORK[args.preset]
        net_dict = merge(network_preset(net_name).to_dict(), dotted_to_nested(net_ov))
        net_cfg = NetworkConfig.from_dict(net_dict)
        base = load_config(args.preset)
        cfg = load_config(
            args.preset, {**pipeline_overrides(net_cfg, base), "matcher.name": "fpfh", **pipe_ov}
        )
        tdict = {"lr_decay_epochs": 4 if args.preset == "kitti" else 1, "seed": args.seed}
        for key, val in (
            ("epochs", args.epochs),
            ("steps_per_epoch", args.steps_per_epoch),
            ("local_stages", args.local_stages),
            ("lr", args.lr),
        ):
            if val is not None:
                tdict[key] = val
        if not net_cfg.encoder.local_stages:
            tdict["local_stages"] = 0
        tdict.update(train_ov)
        tcfg = TrainConfig.from_dict(tdict)
        device = resolve_device(args.device)
        set_threads(args.threads)
        torch.manual_seed(args.seed)
        train_set, val_set = load_data(args, cfg)
        net = DIPRNetwork(net_cfg)
        if args.init:
            init_net, _ = ckpt.load_checkpoint(args.init)
            net.load_state_dict(init_net.state_dict(), strict=True)
        words = argv if argv is not None else sys.argv[1:]
        meta = {
            "command": "dipr_train " + " ".join(shlex.quote(a) for a in words),
            "data": args.data,
            "network_preset": net_name,
            "train_pairs": len(train_set),
            "val_pairs": len(val_set),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "pipeline_overrides": pipeline_overrides(net_cfg, base),
        }
        kind = train_set[0].kind if len(train_set) else "lidar"
        trainer = Trainer(
            net,
            cfg,
            tcfg,
            train_set,
            val_set,
            args.out,
            device,
            augmentation_for(kind),
            meta,
            progress=False if args.no_progress else None,
        )
        if args.resume:
            trainer.resume(Path(args.out) / "last.pt")
        trainer.log(
            f"dipr_train: network {net_name} ({parameter_count(net) / 1e6:.2f} M parameters), "
            f"{len(train_set)} training / {len(val_set)} validation pairs, {tcfg.epochs} epochs, "
            f"device {device}, {trainer.world} process(es)"
        )
        result = trainer.run()
        if args.export and trainer.rank == 0:
            src = result.best or result.last
            path = export_weights(src, args.export, {"exported_from": str(src)}, half=args.export_half)
            trainer.log(f"exported {src} -> {path} ({path.stat().st_size / 1e6:.1f} MB)")
    except (DiprError, ValueError, OSError) as exc:
        print(f"dipr_train: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
