"""The dynamic-iteration pipeline: global stage, SC Classifier, local stages on Refined Nodes."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .config import DiprConfig, load_config
from .errors import InputError
from .geometry import is_rigid
from .lgr import LGRResult, local_to_global_registration
from .matchers import CloudFeatures, Matcher, Nodes, make_matcher
from .matchers.learned import adapt_config
from .matching import coarse_matching, point_to_node_partition
from .ops import as_points, finite_points
from .pyramid import Pyramid
from .refined_nodes import refine_nodes
from .sc_classifier import SCClassifier


@dataclass
class StageRecord:
    """What one stage did."""
    name: str  # "global", "local_1", ...
    score: float  # exit metric (SC by default)
    num_nodes: tuple  # (target, source) coarse nodes
    num_node_correspondences: int
    num_correspondences: int
    num_inliers: int
    num_hypotheses: int
    time_s: float
    valid: bool
    accepted: bool = False  # its transform is the one returned
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class Result:
    """Registration of source into target: p_target = R p_source + t."""
    transform: np.ndarray  # (4, 4) float64 T_target_source
    success: bool  # False: no trustworthy transform (see failure_reason); transform is then identity
    exit_stage: str  # stage whose transform is returned, or "failed"
    stop_reason: str  # why the loop ended
    stages: list  # [StageRecord]
    timings: dict  # seconds: pyramid, features, per stage, refine, total
    num_points: dict  # input / finite / fine / nodes counts per cloud
    correspondences: dict  # numpy: target (L, 3), source (L, 3), scores (L,), inliers (L,)
    failure_reason: str = ""
    refined: bool = False

    @property
    def stages_run(self) -> int:
        return len(self.stages)

    def to_dict(self, with_correspondences: bool = False) -> dict:
        d = {"transform": self.transform.tolist(), "success": self.success,
             "exit_stage": self.exit_stage, "stop_reason": self.stop_reason,
             "stages_run": self.stages_run, "stages": [s.to_dict() for s in self.stages],
             "timings": self.timings, "num_points": self.num_points,
             "failure_reason": self.failure_reason, "refined": self.refined}
        if with_correspondences:
            d["correspondences"] = {k: v.tolist() for k, v in self.correspondences.items()}
        return d


def resolve_device(name: str) -> torch.device:
    """torch device for 'cpu', 'cuda' or 'auto' (cuda when present)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' requested but torch sees no CUDA device; use 'cpu' or 'auto'")
    return torch.device(name)


class DiprPipeline:
    """Holds a config and a matcher; `register` runs the dynamic iteration on one pair."""

    def __init__(self, config: DiprConfig | str | dict = "kitti", overrides: dict | None = None,
                 matcher: Matcher | None = None):
        """`matcher` replaces the one the config names (e.g. a network being trained)."""
        self.cfg = load_config(config, overrides)
        if matcher is None:
            self.cfg = adapt_config(self.cfg, overrides)
        self.device = resolve_device(self.cfg.pipeline.device)
        self.matcher = matcher if matcher is not None else make_matcher(self.cfg, self.device)
        self.classifier = SCClassifier(self.cfg.classifier)

    # -- helpers -------------------------------------------------------------------------------
    def _sync(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _prepare(self, points, name: str, rng: np.random.Generator, counts: dict) -> Pyramid:
        arr = as_points(points, name)
        counts[f"{name}_input"] = len(arr)
        arr = finite_points(arr)
        counts[f"{name}_finite"] = len(arr)
        if len(arr) == 0:
            raise InputError(f"{name}: no finite points (input had {counts[f'{name}_input']} rows)")
        cap = self.cfg.pyramid.max_points
        if cap and len(arr) > cap:
            arr = arr[np.sort(rng.choice(len(arr), size=cap, replace=False))]
        pyr = Pyramid(arr, self.cfg.pyramid)
        fine = len(pyr.points[self.cfg.pyramid.fine_level])
        counts[f"{name}_fine"] = fine
        counts[f"{name}_nodes"] = len(pyr.points[-1])
        if fine < self.cfg.pipeline.min_points:
            raise InputError(f"{name}: {fine} points at pyramid level {self.cfg.pyramid.fine_level} "
                             f"(voxel {pyr.voxel_size(self.cfg.pyramid.fine_level):.3g} m) from "
                             f"{len(arr)} finite input points; at least "
                             f"{self.cfg.pipeline.min_points} needed (pipeline.min_points). The "
                             f"cloud is too small or too sparse for preset '{self.cfg.name}'.")
        if len(pyr.points[-1]) < 2:
            raise InputError(f"{name}: the cloud spans fewer than 2 coarse nodes "
                             f"(voxel {pyr.voxel_size(pyr.num_levels - 1):.3g} m); it is too "
                             f"small in extent for preset '{self.cfg.name}'")
        return pyr

    def make_nodes(self, cloud: CloudFeatures, points: torch.Tensor, fine_index=None) -> Nodes:
        """Nodes at `points` (M, 3) with their patches of the cloud's fine points."""
        masks, knn_idx, knn_masks = point_to_node_partition(cloud.fine_points, points,
                                                            self.cfg.matching.points_per_patch)
        return Nodes(points, fine_index, masks, knn_idx, knn_masks)

    def run_stage(self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes,
                  src_nodes: Nodes) -> LGRResult:
        """One Basic Matching Module pass (node encoding, coarse + point matching, LGR)."""
        m = self.cfg.matching
        ref_f, src_f = self.matcher.encode_nodes(stage, ref, src, ref_nodes, src_nodes)
        ref_idx, src_idx, _ = coarse_matching(ref_f, src_f, ref_nodes.node_masks, src_nodes.node_masks,
                                              m.num_correspondences,
                                              self.matcher.coarse_temperature(stage),
                                              m.dual_normalization)
        pad = lambda x: torch.cat([x, x.new_zeros(1, x.shape[1])])  # noqa: E731
        ref_knn = ref_nodes.knn_indices[ref_idx]  # (C, K)
        src_knn = src_nodes.knn_indices[src_idx]
        ref_masks, src_masks = ref_nodes.knn_masks[ref_idx], src_nodes.knn_masks[src_idx]
        ref_pts, src_pts = pad(ref.fine_points)[ref_knn], pad(src.fine_points)[src_knn]  # (C, K, 3)
        scores = self.matcher.patch_scores(stage, pad(ref.fine_feats)[ref_knn],
                                           pad(src.fine_feats)[src_knn], ref_masks, src_masks)
        result = local_to_global_registration(ref_pts, src_pts, ref_masks, src_masks, scores, self.cfg.lgr)
        result.num_node_correspondences = len(ref_idx)
        return result

    def _record(self, name, result: LGRResult, score, ref_nodes, src_nodes, t0) -> StageRecord:
        self._sync()
        return StageRecord(name=name, score=float(score),
                           num_nodes=(int(ref_nodes.points.shape[0]), int(src_nodes.points.shape[0])),
                           num_node_correspondences=result.num_node_correspondences,
                           num_correspondences=int(len(result.corr_scores)),
                           num_inliers=result.num_inliers, num_hypotheses=result.num_hypotheses,
                           time_s=time.perf_counter() - t0, valid=result.valid)

    def check_cloud(self, points, name: str = "points") -> None:
        """Raise InputError when `points` cannot be registered with this configuration."""
        self._prepare(points, name, np.random.default_rng(self.cfg.pipeline.seed), {})

    # -- main entry ----------------------------------------------------------------------------
    @torch.inference_mode()
    def register(self, source, target) -> Result:
        """T_target_source for (N, 3) source and (M, 3) target clouds (metres).

        Raises InputError for unusable clouds; returns success=False when no trustworthy
        transform was found.
        """
        cfg = self.cfg
        rng = np.random.default_rng(cfg.pipeline.seed)
        torch.manual_seed(cfg.pipeline.seed)
        timings: dict = {}
        counts: dict = {}
        t_start = time.perf_counter()
        ref_pyr = self._prepare(target, "target", rng, counts)
        src_pyr = self._prepare(source, "source", rng, counts)
        timings["pyramid"] = time.perf_counter() - t_start
        for name, pyr in (("target", ref_pyr), ("source", src_pyr)):
            reason = self._degenerate(pyr)
            if reason:
                timings["total"] = time.perf_counter() - t_start
                return Result(transform=np.eye(4), success=False, exit_stage="failed",
                              stop_reason="degenerate_input", stages=[], timings=timings,
                              num_points=counts, correspondences=_empty_correspondences(),
                              failure_reason=f"{name}: {reason}")
        t = time.perf_counter()
        ref, src = self.matcher.describe(ref_pyr), self.matcher.describe(src_pyr)
        self._sync()
        timings["features"] = time.perf_counter() - t

        stages: list[StageRecord] = []
        results: list[LGRResult] = []
        t = time.perf_counter()
        ref_nodes, src_nodes = self.make_nodes(ref, ref.node_points), self.make_nodes(src, src.node_points)
        res = self.run_stage(0, ref, src, ref_nodes, src_nodes)
        score = self.classifier.score(res)
        stages.append(self._record("global", res, score, ref_nodes, src_nodes, t))
        results.append(res)
        kept = 0
        n_global = (len(ref.node_points), len(src.node_points))
        stop_reason = "max_iterations"
        if not res.valid:
            stop_reason = "no_hypothesis"
        elif self.classifier.exit_after_global(score):
            stop_reason = "global_threshold"
        else:
            for it in range(1, cfg.pipeline.max_local_iterations + 1):
                prev = results[kept]
                if prev.num_inliers < 2:
                    stop_reason = "too_few_correspondences"
                    break
                t = time.perf_counter()
                inl = prev.inlier_masks
                ref_rn = refine_nodes(prev.ref_corr_points[inl].cpu().numpy().astype(np.float64),
                                      prev.corr_scores[inl].cpu().numpy(), ref_pyr.points[cfg.pyramid.fine_level],
                                      n_global[0], it, cfg.refined_nodes, rng)
                src_rn = refine_nodes(prev.src_corr_points[inl].cpu().numpy().astype(np.float64),
                                      prev.corr_scores[inl].cpu().numpy(), src_pyr.points[cfg.pyramid.fine_level],
                                      n_global[1], it, cfg.refined_nodes, rng)
                if min(len(ref_rn.indices), len(src_rn.indices)) < cfg.refined_nodes.min_nodes:
                    stop_reason = "too_few_refined_nodes"
                    break
                ri = torch.from_numpy(ref_rn.indices).to(self.device)
                si = torch.from_numpy(src_rn.indices).to(self.device)
                ref_nodes = self.make_nodes(ref, ref.fine_points[ri], ri)
                src_nodes = self.make_nodes(src, src.fine_points[si], si)
                res = self.run_stage(it, ref, src, ref_nodes, src_nodes)
                score = self.classifier.score(res)
                rec = self._record(f"local_{it}", res, score, ref_nodes, src_nodes, t)
                rec.info = {"clusters": [ref_rn.num_clusters, src_rn.num_clusters],
                            "eps": [ref_rn.eps, src_rn.eps], "min_pts": [ref_rn.min_pts, src_rn.min_pts],
                            "radius": [ref_rn.radius, src_rn.radius]}
                stages.append(rec)
                results.append(res)
                if not res.valid or self.classifier.stop_local(it, stages[kept].score, score):
                    stop_reason = "no_hypothesis" if not res.valid else "local_threshold"
                    break
                kept = it
        for s in stages:
            timings[s.name] = s.time_s
        stages[kept].accepted = True
        best = results[kept]
        T = best.transform.double().cpu().numpy()
        corr = {"target": best.ref_corr_points.cpu().numpy(), "source": best.src_corr_points.cpu().numpy(),
                "scores": best.corr_scores.cpu().numpy(), "inliers": best.inlier_masks.cpu().numpy()}
        success, reason = self._judge(best, T)
        refined = False
        if success and cfg.pipeline.refine == "icp":
            from .refine import point_to_plane_icp
            t = time.perf_counter()
            T = point_to_plane_icp(src_pyr.points[0], ref_pyr.points[0], T, cfg.icp)
            timings["refine"] = time.perf_counter() - t
            refined = True
        timings["total"] = time.perf_counter() - t_start
        if not success:
            T = np.eye(4)
        return Result(transform=T, success=success, exit_stage=stages[kept].name if success else "failed",
                      stop_reason=stop_reason, stages=stages, timings=timings, num_points=counts,
                      correspondences=corr, failure_reason=reason, refined=refined)

    def _degenerate(self, pyr: Pyramid) -> str:
        """Why the fine level cannot constrain a rigid transform (all on one plane / line), or ''."""
        fine = pyr.points[self.cfg.pyramid.fine_level]
        sv = np.sqrt(np.clip(np.linalg.eigvalsh(np.cov(fine.T)), 0.0, None))  # ascending std devs
        tol = 0.25 * pyr.voxel_size(self.cfg.pyramid.fine_level)
        if sv[1] < tol:
            return f"degenerate geometry: the points lie (nearly) on a line (std {sv[1]:.3g} m across)"
        if sv[0] < tol:
            return (f"degenerate geometry: the points lie (nearly) on one plane (std {sv[0]:.3g} m "
                    f"off it); no rigid transform can be trusted")
        return ""

    def _judge(self, best: LGRResult, T: np.ndarray) -> tuple[bool, str]:
        """Is the kept stage's transform trustworthy? (enough inliers, spread in 3D, rigid)."""
        if not best.valid:
            return False, "no patch pair produced a transform hypothesis (no matches)"
        n_in = best.num_inliers
        if n_in < self.cfg.pipeline.min_inliers:
            return False, (f"{n_in} inlier correspondences, fewer than pipeline.min_inliers = "
                           f"{self.cfg.pipeline.min_inliers}")
        src_in = best.src_corr_points[best.inlier_masks].double()
        centred = src_in - src_in.mean(0)
        ev = torch.linalg.eigvalsh(centred.T @ centred / len(src_in))
        if float(ev[1]) < (0.1 * self.cfg.lgr.acceptance_radius) ** 2:
            return False, "inlier correspondences are (nearly) collinear: the rotation is unconstrained"
        if not is_rigid(T, tol=1e-4):
            return False, "the estimated transform is not a proper rigid transform"
        return True, ""


def _empty_correspondences() -> dict:
    z = np.zeros((0, 3), dtype=np.float32)
    return {"target": z, "source": z.copy(), "scores": np.zeros(0, np.float32),
            "inliers": np.zeros(0, bool)}


def register(source, target, config: DiprConfig | str | dict = "kitti",
             overrides: dict | None = None) -> Result:
    """One-shot `DiprPipeline(config, overrides).register(source, target)`."""
    return DiprPipeline(config, overrides).register(source, target)
