"""Training of the learned DIPR network: losses over the global and local stages of one pair,
Adam with step decay, gradient clipping, per-epoch validation with the pipeline (RR / RRE / RTE),
checkpoints with resume, and data parallelism over `torchrun` processes (DistributedDataParallel).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn as nn

from ..core.config import DiprConfig, from_dict, setting
from ..core.evaluation import evaluate
from ..core.geometry import apply_transform, overlap_mask
from ..core.matchers.base import CloudFeatures
from ..core.pipeline import DiprPipeline
from ..core.pyramid import Pyramid
from ..io.output_files import LineFile, OutputError, cannot_write
from ..io.pairs import PairSample
from ..sim.pairs import derive_seed
from .checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from .datasets import Augmentation, augment_pair
from .losses import stage_loss
from .matcher import LearnedMatcher
from .model import DIPRNetwork


@dataclass
class TrainConfig:
    """Optimisation schedule and what each step trains."""

    epochs: int = setting(40, lo=1, doc="epochs (paper 40)")
    steps_per_epoch: int = setting(0, lo=0, doc="pairs per epoch (0 = the whole training set)")
    lr: float = setting(1e-4, lo=0.0, lo_open=True, doc="Adam learning rate")
    weight_decay: float = setting(1e-6, lo=0.0, doc="Adam weight decay")
    lr_decay: float = setting(0.95, lo=0.0, hi=1.0, lo_open=True, doc="learning-rate factor per decay period")
    lr_decay_epochs: int = setting(4, lo=1, doc="epochs per decay period (KITTI 4, 3DMatch 1)")
    grad_clip: float = setting(10.0, lo=0.0, doc="max global gradient norm (0 = off)")
    local_stages: int = setting(1, lo=0, hi=4, doc="local stages trained after the global one")
    seed: int = setting(0, lo=0, doc="seed of order, augmentation and loss sampling")
    val_pairs: int = setting(0, lo=0, doc="validation pairs used per epoch (0 = all)")
    augment: bool = setting(True, doc="apply the sensor / pose augmentation")
    max_points: int = setting(30000, lo=0, doc="random subsample of each training cloud (0 = off)")
    min_matches: int = setting(
        10, lo=1, doc="GT-consistent matches below which local nodes are teacher-forced"
    )

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        return from_dict(cls, data)


def detached(c: CloudFeatures) -> CloudFeatures:
    """The same features without gradients (for the no-grad matching passes)."""
    return CloudFeatures(
        c.pyramid,
        c.fine_points,
        c.fine_feats.detach(),
        c.node_points,
        {k: v.detach() if isinstance(v, torch.Tensor) else v for k, v in c.extra.items()},
    )


def _matched_points(
    res, T: np.ndarray, ref_fine: np.ndarray, src_fine: np.ndarray, radius: float, min_matches: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(ref points, src points, scores) that seed the next stage's Refined Nodes, and whether they
    were teacher-forced: the stage's inliers when enough of them agree with the ground truth, else
    its GT-consistent correspondences, else the fine points in the GT overlap."""
    if res.valid and len(res.corr_scores):
        rp = res.ref_corr_points.double().cpu().numpy()
        sp = res.src_corr_points.double().cpu().numpy()
        sc = res.corr_scores.float().cpu().numpy()
        inl = res.inlier_masks.cpu().numpy()
        good = np.linalg.norm(apply_transform(sp, T) - rp, axis=1) < radius
        if (good & inl).sum() >= min_matches:
            return rp[inl], sp[inl], sc[inl], False
        if good.sum() >= min_matches:
            return rp[good], sp[good], sc[good], True
    ref_in = overlap_mask(ref_fine, src_fine, np.linalg.inv(T), radius)
    src_in = overlap_mask(src_fine, ref_fine, T, radius)
    return ref_fine[ref_in], src_fine[src_in], None, True


def _ones(x: np.ndarray) -> np.ndarray:
    return np.ones(len(x), np.float32)


class PairLoss(nn.Module):
    """Loss of one pair over the global stage and `local_stages` local stages (mean over stages).

    The local stages' nodes come from the pair's own previous stage (Refined Nodes on its inlier
    correspondences, as at inference), teacher-forced by the ground truth when that stage found
    fewer than `min_matches` correct matches. Wrapped by DistributedDataParallel in multi-process
    training (forward is the whole step)."""

    def __init__(self, network: DIPRNetwork, cfg: DiprConfig, train: TrainConfig):
        super().__init__()
        self.network, self.cfg, self.train_cfg = network, cfg, train
        self.pipe = DiprPipeline(cfg, matcher=_TrainingMatcher(cfg, network))

    def forward(self, sample: PairSample, rng: np.random.Generator, generator: torch.Generator) -> dict:
        net, cfg, pipe = self.network, self.cfg, self.pipe
        dev = net.device
        ref_pyr, src_pyr = Pyramid(sample.target, cfg.pyramid), Pyramid(sample.source, cfg.pyramid)
        T_np = sample.T_target_source
        T = torch.tensor(T_np, dtype=torch.float32, device=dev)
        ref, src = net.cloud_features(ref_pyr), net.cloud_features(src_pyr)
        ref_d, src_d = detached(ref), detached(src)
        with torch.no_grad():
            ref_nodes = pipe.make_nodes(ref, ref.node_points)
            src_nodes = pipe.make_nodes(src, src.node_points)
        stages = [stage_loss(net, 0, ref, src, ref_nodes, src_nodes, T, generator=generator)]
        forced = 0
        fine = cfg.pyramid.fine_level
        ref_fine, src_fine = ref_pyr.points[fine], src_pyr.points[fine]
        for it in range(1, self.train_cfg.local_stages + 1):
            with torch.no_grad():
                res = pipe.run_stage(it - 1, ref_d, src_d, ref_nodes, src_nodes)
                rp, sp, sc, tf = _matched_points(
                    res, T_np, ref_fine, src_fine, cfg.lgr.acceptance_radius, self.train_cfg.min_matches
                )
                forced += int(tf)
                scores = (sc, sc) if sc is not None else (_ones(rp), _ones(sp))
                nodes = pipe.refined_nodes(it, ref, src, (rp, sp), scores, rng)
                if nodes is None:
                    break
                ref_nodes, src_nodes, _ = nodes
            stages.append(stage_loss(net, it, ref, src, ref_nodes, src_nodes, T, generator=generator))
        loss = sum(s["loss"] for s in stages) / len(stages)
        return {
            "loss": loss,
            "coarse": [float(s["coarse"].detach()) for s in stages],
            "fine": [float(s["fine"].detach()) for s in stages],
            "stages": len(stages),
            "teacher_forced": forced,
        }


class _TrainingMatcher(LearnedMatcher):
    """LearnedMatcher around the network being trained (no checkpoint, no mode switches)."""

    def __init__(self, cfg: DiprConfig, network: DIPRNetwork):
        self._setup(cfg, network.device, network, {})
        self.weights = None


# ---------------------------------------------------------------------------------------------
# validation


def validate(network: DIPRNetwork, cfg: DiprConfig, samples: Sequence[PairSample]) -> dict:
    """Register each pair with the pipeline and this network: RR, median RRE / RTE, time."""
    was_training = network.training
    network.eval()
    pipe = DiprPipeline(cfg, matcher=LearnedMatcher.from_network(cfg, network.device, network))
    rows = []
    for s in samples:
        t = time.perf_counter()
        res = pipe.register(s.source, s.target)
        dt = time.perf_counter() - t
        ev = evaluate(
            res.transform,
            s.T_target_source,
            s.benchmark,
            s.source if s.kind == "rgbd" else None,
            s.target if s.kind == "rgbd" else None,
            registered=res.success,
        )
        rows.append(
            {
                "id": s.id,
                "success": ev["success"],
                "rre_deg": ev["rre_deg"],
                "rte_m": ev["rte_m"],
                "exit": res.exit_stage,
                "time_s": dt,
            }
        )
    network.train(was_training)
    ok = [r for r in rows if r["success"]]
    med = lambda k: float(np.median([r[k] for r in ok])) if ok else None
    return {
        "pairs": len(rows),
        "rr": len(ok) / max(len(rows), 1),
        "median_rre_deg": med("rre_deg"),
        "median_rte_m": med("rte_m"),
        "median_time_s": float(np.median([r["time_s"] for r in rows])) if rows else None,
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------
# the loop


@dataclass
class TrainResult:
    """What a training run produced."""

    out_dir: Path
    last: Path
    best: Path | None
    log: list = field(default_factory=list)


def _dist_info() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment (single process: 0, 1, 0)."""
    return (
        int(os.environ.get("RANK", 0)),
        int(os.environ.get("WORLD_SIZE", 1)),
        int(os.environ.get("LOCAL_RANK", 0)),
    )


class Trainer:
    """Runs epochs over a training set; validates, logs and checkpoints after each epoch."""

    def __init__(
        self,
        network: DIPRNetwork,
        cfg: DiprConfig,
        train: TrainConfig,
        train_set: Sequence[PairSample],
        val_set: Sequence[PairSample],
        out_dir: str | Path,
        device: torch.device | str = "cpu",
        augmentation: Augmentation | None = None,
        metadata: dict | None = None,
        progress: bool | None = None,
        log: Callable[[str], None] = print,
    ):
        from .config import check_compatible

        check_compatible(network.cfg, cfg)
        if len(train_set) == 0:
            raise ValueError("the training set is empty")
        self.rank, self.world, self.local_rank = _dist_info()
        self.device = torch.device(device)
        if self.world > 1 and self.device.type == "cuda":
            self.device = torch.device("cuda", self.local_rank)
        self.network = network.to(self.device)
        self.cfg, self.train_cfg = cfg, train
        self.train_set, self.val_set = train_set, val_set
        self.out_dir = Path(out_dir)
        self.aug = augmentation if train.augment else None
        if self.aug is not None and train.max_points:
            self.aug.max_points = train.max_points
        self.metadata = dict(metadata or {})
        self.progress, self.log = progress, (log if self.rank == 0 else (lambda *_: None))
        self.loss_module: nn.Module = PairLoss(self.network, cfg, train)
        if self.world > 1:
            import torch.distributed as dist

            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
            self.loss_module = nn.parallel.DistributedDataParallel(
                self.loss_module,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True,
            )
        self.optimizer = torch.optim.Adam(
            self.network.parameters(), lr=train.lr, weight_decay=train.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=train.lr_decay_epochs, gamma=train.lr_decay
        )
        self.epoch = 0
        self.history: list[dict] = []
        self.best_rr = -1.0
        self._saved_epoch: int | None = None  # the epoch last.pt holds

    # -- checkpoints -----------------------------------------------------------------------------
    def _meta(self) -> dict:
        return {
            **self.metadata,
            "epoch": self.epoch,
            "train_config": asdict(self.train_cfg),
            "pipeline_config": self.cfg.name,
            "history": self.history,
        }

    def save(self, name: str, with_state: bool = True) -> Path:
        state = None
        if with_state:
            state = {
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "epoch": self.epoch,
                "best_rr": self.best_rr,
            }
        return save_checkpoint(self.out_dir / name, self.network, self._meta(), state)

    def resume(self, path: str | Path) -> None:
        """Continue from a checkpoint written by `save` (weights, optimizer, schedule, history);
        CheckpointError in one line when it holds no usable training state for this run."""
        data = read_checkpoint(path, map_location=self.device)
        state = data.get("training_state")
        if state is None:
            raise ValueError(
                f"{path}: holds weights only (no optimizer / schedule state); it can "
                f"initialise a network but not resume a run"
            )
        _check_training_state(path, state)
        try:
            self.network.load_state_dict(data["state_dict"], strict=True)
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(
                f"{path}: its weights do not fit the network being trained ({_first_line(exc)}); {_SAME_RUN}"
            ) from None
        try:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
        except (ValueError, KeyError, TypeError, RuntimeError) as exc:
            raise CheckpointError(
                f"{path}: its training_state does not fit this run's optimizer "
                f"and schedule ({type(exc).__name__}: {_first_line(exc)}); "
                f"{_SAME_RUN}"
            ) from None
        self.epoch = int(state["epoch"])
        self._saved_epoch = self.epoch
        self.best_rr = float(state.get("best_rr", -1.0))
        old = data.get("metadata", {})
        self.history = list(old.get("history", []))
        earlier = list(old.get("commands", [])) + ([old["command"]] if old.get("command") else [])
        if earlier:  # the commands of the earlier segments of this run, oldest first
            self.metadata["commands"] = earlier
        self.log(f"resumed {path} at epoch {self.epoch}")

    # -- epochs ----------------------------------------------------------------------------------
    def _order(self, epoch: int) -> np.ndarray:
        rng = np.random.default_rng(derive_seed(self.train_cfg.seed, epoch))
        order = rng.permutation(len(self.train_set))
        n = self.train_cfg.steps_per_epoch or len(order)
        order = np.resize(order, n)  # repeats the permutation when steps > pairs
        return order[self.rank :: self.world]

    def train_epoch(self) -> dict:
        from ..io.reporting import Progress

        tc = self.train_cfg
        self.network.train()
        order = self._order(self.epoch)
        bar = Progress(len(order), unit="pairs", enabled=self.progress if self.rank == 0 else False)
        losses, coarse, fine, forced, skipped = [], [], [], 0, 0
        t0 = time.perf_counter()
        for k, idx in enumerate(order):
            seed = derive_seed(tc.seed, self.epoch, int(idx), k)
            rng = np.random.default_rng(seed)
            gen = torch.Generator().manual_seed(seed % (2**63))
            sample = augment_pair(self.train_set[int(idx)], rng, self.aug)
            try:
                out = self.loss_module(sample, rng, gen)
            except (ValueError, RuntimeError) as exc:
                if "out of memory" in str(exc).lower():
                    raise
                skipped += 1
                self.log(f"  skipped {sample.id}: {type(exc).__name__}: {exc}")
                continue
            self.optimizer.zero_grad(set_to_none=True)
            out["loss"].backward()
            if tc.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(self.network.parameters(), tc.grad_clip)
            self.optimizer.step()
            lv = float(out["loss"].detach())
            if math.isfinite(lv):
                losses.append(lv)
                coarse.append(out["coarse"][0])
                fine.append(out["fine"][0])
            forced += out["teacher_forced"]
            bar.update(k + 1, f"loss {np.mean(losses[-50:]) if losses else float('nan'):.3f}")
        bar.close()
        self.scheduler.step()
        return {
            "loss": float(np.mean(losses)) if losses else None,
            "coarse_global": float(np.mean(coarse)) if coarse else None,
            "fine_global": float(np.mean(fine)) if fine else None,
            "steps": len(losses),
            "skipped": skipped,
            "teacher_forced": forced,
            "time_s": time.perf_counter() - t0,
        }

    def run(self) -> TrainResult:
        """Train until train.epochs; returns the checkpoint paths and the per-epoch log."""
        tc = self.train_cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.out_dir / "train_log.jsonl"
        best = self.out_dir / "best.pt" if (self.out_dir / "best.pt").is_file() else None
        while self.epoch < tc.epochs:
            lr = self.optimizer.param_groups[0]["lr"]
            stats = self.train_epoch()
            self.epoch += 1
            val = None
            if self.rank == 0 and len(self.val_set):
                n = tc.val_pairs or len(self.val_set)
                val = validate(
                    self.network, self.cfg, [self.val_set[i] for i in range(min(n, len(self.val_set)))]
                )
            entry = {"epoch": self.epoch, "lr": lr, **stats}
            if val is not None:
                entry.update({f"val_{k}": v for k, v in val.items() if k != "rows"})
            self.history.append(entry)
            if self.rank == 0:
                self.log(_epoch_line(entry))
                best = self._write_epoch(entry, val, log_path) or best
            if self.world > 1:
                import torch.distributed as dist

                dist.barrier()
        return TrainResult(self.out_dir, self.out_dir / "last.pt", best, self.history)

    def _write_epoch(self, entry: dict, val: dict | None, log_path: Path) -> Path | None:
        """The epoch's line in train_log.jsonl, last.pt and (a best validation RR) best.pt; the
        new best.pt or None. When one cannot be written: OutputError saying what was kept (the
        log line of an epoch whose last.pt failed is taken back, so that the two agree)."""
        try:
            log = LineFile(log_path, append=True)
            try:
                self._log_line(log, entry)
                try:
                    self.save("last.pt")
                except OutputError:
                    log.undo_last()
                    raise
            finally:
                log.close()
            self._saved_epoch = self.epoch
            if val is not None and val["rr"] >= self.best_rr:
                self.best_rr = val["rr"]
                return self.save("best.pt", with_state=False)
            return None
        except OutputError as exc:
            raise OutputError(f"{exc}; training stopped after epoch {self.epoch}: {self._kept()}") from None

    @staticmethod
    def _log_line(log: LineFile, entry: dict) -> None:
        try:
            log.write_line(json.dumps(entry))
        except OSError as exc:
            raise OutputError(cannot_write(log.path, exc)) from None

    def _kept(self) -> str:
        """What the output folder still holds after a failed write."""
        if self._saved_epoch is None:
            return "no checkpoint of this run was written"
        return (
            f"{self.out_dir / 'last.pt'} and train_log.jsonl hold epoch {self._saved_epoch} "
            f"(continue with --resume)"
        )


_SAME_RUN = "resume with the --preset, --network and --set options the run was started with"
_STATE_KEYS = {"optimizer": dict, "scheduler": dict, "epoch": int}


def _check_training_state(path, state) -> None:
    """CheckpointError naming the key when `state` is not the training state `save` writes."""
    expected = f"the {', '.join(repr(k) for k in _STATE_KEYS)} that dipr_train writes into last.pt"
    if not isinstance(state, dict):
        raise CheckpointError(
            f"{path}: training_state is {type(state).__name__}, expected a mapping of {expected}"
        )
    for key, typ in _STATE_KEYS.items():
        if key not in state:
            raise CheckpointError(
                f"{path}: training_state lacks '{key}' (expected {expected}); it cannot resume a run"
            )
        if isinstance(state[key], bool) or not isinstance(state[key], typ):
            raise CheckpointError(
                f"{path}: training_state '{key}' is "
                f"{type(state[key]).__name__}, expected {typ.__name__} "
                f"(as dipr_train writes into last.pt)"
            )


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0].strip() if lines else type(exc).__name__


def _epoch_line(e: dict) -> str:
    fmt = lambda v, f: "-" if v is None else format(v, f)
    line = (
        f"epoch {e['epoch']:3d}  lr {e['lr']:.2e}  loss {fmt(e['loss'], '.4f')} "
        f"(coarse {fmt(e['coarse_global'], '.3f')}, fine {fmt(e['fine_global'], '.3f')})  "
        f"steps {e['steps']}  forced {e['teacher_forced']}  {e['time_s']:.0f} s"
    )
    if "val_rr" in e:
        line += (
            f"  | val RR {100 * e['val_rr']:.1f} %  RRE {fmt(e['val_median_rre_deg'], '.2f')} deg  "
            f"RTE {fmt(e['val_median_rte_m'], '.3f')} m"
        )
    return line


def export_weights(src: str | Path, dst: str | Path, extra: dict | None = None, half: bool = False) -> Path:
    """Weights-only copy of a training checkpoint (no optimizer state) with merged metadata;
    `half`: parameters stored as float16 (the shipped size)."""
    from .checkpoint import load_checkpoint

    net, meta = load_checkpoint(src)
    meta = {**meta, **(extra or {}), "stored_parameters": "float16" if half else "float32"}
    return save_checkpoint(dst, net, meta, half=half)


def model_card(path: str | Path, title: str = "") -> str:
    """Markdown description of a checkpoint: network, data, commands, per-epoch log."""
    data = read_checkpoint(path)
    meta, cfg = data.get("metadata", {}), data["config"]
    fmt = lambda v, f: "-" if v is None else format(v, f)
    b, e = cfg["backbone"], cfg["encoder"]
    params = sum(v.numel() for v in data["state_dict"].values())
    lines = [
        f"# {title or Path(path).name}",
        "",
        f"- network preset `{meta.get('network_preset', cfg['name'])}`: {params / 1e6:.2f} M parameters "
        f"(tensor elements), KPConv init width {b['init_dim']}, {b['num_levels']} levels of "
        f"{b['voxel_size']} m, Deeper Sampling {b['deeper_sampling']}, transformer {e['hidden_dim']}, "
        f"shared encoder {e['shared_encoder']}, local encoder {e['local_stages']}, "
        f"Sinkhorn iterations {cfg['head']['sinkhorn_iterations']}",
        f"- data: {meta.get('data')}, {meta.get('train_pairs')} training / {meta.get('val_pairs')} "
        f"validation pairs; trained {meta.get('epoch')} epochs",
    ]
    for c in meta.get("commands", []):
        lines.append(f"- earlier segment: `{c}`")
    lines.append(f"- command{' (last segment)' if meta.get('commands') else ''}: `{meta.get('command')}`")
    lines += [
        "",
        "| epoch | lr | loss | coarse (global) | fine (global) | steps | teacher-forced | time s | "
        "val RR | val RRE deg | val RTE m |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for h in meta.get("history", []):
        rr = h.get("val_rr")
        lines.append(
            f"| {h['epoch']} | {h['lr']:.2e} | {fmt(h['loss'], '.4f')} | "
            f"{fmt(h['coarse_global'], '.3f')} | {fmt(h['fine_global'], '.3f')} | {h['steps']} | "
            f"{h['teacher_forced']} | {h['time_s']:.0f} | "
            f"{fmt(None if rr is None else 100 * rr, '.1f')} % | "
            f"{fmt(h.get('val_median_rre_deg'), '.2f')} | "
            f"{fmt(h.get('val_median_rte_m'), '.3f')} |"
        )
    return "\n".join(lines) + "\n"


def set_threads(n: int) -> None:
    """Intra-op threads for CPU training (0 = torch's default)."""
    if n > 0:
        torch.set_num_threads(n)


__all__ = [
    "TrainConfig",
    "PairLoss",
    "Trainer",
    "TrainResult",
    "validate",
    "export_weights",
    "model_card",
    "set_threads",
]
