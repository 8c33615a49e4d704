"""The dynamic-iteration pipeline: (prior stage,) global stage, SC Classifier, local stages on
Refined Nodes, acceptance, optional ICP."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from . import threads
from .acceptance import Acceptance, check, measure
from .config import REFINEMENTS, DiprConfig, load_config
from .errors import Cancelled, ConfigError, InputError
from .geometry import is_rigid, relative_rotation_error, relative_translation_error
from .lgr import LGRResult
from .matchers import CloudFeatures, Matcher, Nodes, adapt_config, make_matcher
from .matching import DENSE_ENTRIES, prior_pair_mask
from .prepared import MIB, PreparedCloud, check_memory, make_nodes, prepare_cloud, settings_key
from .refine import point_to_plane_icp
from .refined_nodes import refine_nodes
from .sc_classifier import SCClassifier, sc_metric
from .stages import BasicMatchingModule, Stage, StageRecord, StopReason, stage_record

PRIOR_STAGE = "prior"


@dataclass
class Result:
    """Registration of source into target: p_target = R p_source + t."""

    transform: np.ndarray  # (4, 4) float64 T_target_source
    success: bool  # False: no trustworthy transform (see failure_reason); transform is then identity
    exit_stage: str  # stage whose transform is returned ("prior", "global", "local_i"), or "failed"
    stop_reason: str  # why the loop ended (a StopReason value)
    stages: list  # [StageRecord], the prior stage first when one ran
    timings: dict  # seconds: pyramid, features (spent in this call), per stage, refine, total
    num_points: dict  # input / finite / fine / nodes counts per cloud
    correspondences: dict  # numpy: target (L, 3), source (L, 3), scores (L,), inliers (L,)
    failure_reason: str = ""
    refined: bool = False
    prior: str = ""  # "" (none given), "accepted" or "rejected: <why>" (the global stage ran)
    warnings: list = field(default_factory=list)  # e.g. float32 input too coarse far from the origin
    acceptance: Acceptance | None = None  # the measures behind `success` (None: no stage ran)

    @property
    def stages_run(self) -> int:
        """DIPR stages run (global and local; the prior stage is not counted)."""
        return sum(s.name != PRIOR_STAGE for s in self.stages)

    def to_dict(self, with_correspondences: bool = False) -> dict:
        d = {
            "transform": self.transform.tolist(),
            "success": self.success,
            "exit_stage": self.exit_stage,
            "stop_reason": self.stop_reason,
            "stages_run": self.stages_run,
            "stages": [s.to_dict() for s in self.stages],
            "timings": self.timings,
            "num_points": self.num_points,
            "failure_reason": self.failure_reason,
            "refined": self.refined,
            "prior": self.prior,
            "warnings": list(self.warnings),
            "acceptance": None if self.acceptance is None else asdict(self.acceptance),
        }
        if with_correspondences:
            d["correspondences"] = {k: v.tolist() for k, v in self.correspondences.items()}
        return d


def resolve_device(name: str) -> torch.device:
    """torch device for 'cpu', 'cuda' or 'auto' (cuda when present); ConfigError for 'cuda'
    without a CUDA device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but torch sees no CUDA device; use 'cpu' or 'auto'")
    return torch.device(name)


def _check_cancel(cancel) -> None:
    if cancel is not None and cancel.is_set():
        raise Cancelled("registration cancelled")


def _prefixed(prefix: str, counts: dict) -> dict:
    return {f"{prefix}_{k}": v for k, v in counts.items()}


def _shift(offset: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


class DiprPipeline:
    """Holds a config and a matcher; `register` runs the dynamic iteration on one pair.

    Constructing one applies its thread policy (pipeline.threads) to the process.
    """

    def __init__(
        self,
        config: DiprConfig | str | dict = "kitti",
        overrides: dict | None = None,
        matcher: Matcher | None = None,
    ):
        """`matcher` replaces the one the config names (e.g. a network being trained)."""
        self.cfg = load_config(config, overrides)
        if matcher is None:
            self.cfg = adapt_config(self.cfg, overrides)
        threads.apply(self.cfg.pipeline.threads)
        self.device = resolve_device(self.cfg.pipeline.device)
        self.matcher = matcher if matcher is not None else make_matcher(self.cfg, self.device)
        self.classifier = SCClassifier(self.cfg.classifier)
        self.key = settings_key(self.cfg, self.device)

    @property
    def matching(self) -> BasicMatchingModule:
        """The Basic Matching Module around the current matcher."""
        return BasicMatchingModule(self.cfg, self.matcher)

    # -- building blocks (also used by the training loop) -------------------------------------
    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @torch.inference_mode()
    def prepare(self, points, name: str = "cloud") -> PreparedCloud:
        """`points` (N, 3) made ready to be registered (as source or target) any number of times.

        Raises InputError for an unusable cloud.
        """
        return prepare_cloud(points, name, self.cfg, self.matcher, self.key, self._sync)

    def check_cloud(self, points, name: str = "points") -> None:
        """Raise InputError when `points` cannot be registered with this configuration."""
        self.prepare(points, name)

    def make_nodes(self, cloud: CloudFeatures, points: torch.Tensor, fine_index=None) -> Nodes:
        """Nodes at `points` (M, 3) with their patches of the cloud's fine points."""
        return make_nodes(cloud, points, self.cfg.matching.points_per_patch, fine_index)

    def run_stage(
        self, stage: int, ref: CloudFeatures, src: CloudFeatures, ref_nodes: Nodes, src_nodes: Nodes
    ) -> LGRResult:
        """One Basic Matching Module pass (node encoding, coarse + point matching, LGR)."""
        return self.matching(stage, ref, src, ref_nodes, src_nodes)

    # -- main entry ----------------------------------------------------------------------------
    @torch.inference_mode()
    def register(
        self, source, target, prior: np.ndarray | None = None, cancel=None, refine: str | None = None
    ) -> Result:
        """T_target_source of a source (N, 3) and a target (M, 3) cloud (metres) or PreparedClouds.

        `prior` (4, 4): a predicted T_target_source (e.g. constant velocity, wheel odometry); the
        stage it restricts is kept only when it passes its check, else the global pipeline runs.
        `cancel`: an object with is_set() (threading.Event); when set, the call raises Cancelled
        between stages. `refine` ("none", "icp"): this call's final refinement instead of
        pipeline.refine (consecutive mode: the local map refines). Raises InputError for
        unusable clouds; returns success=False when no trustworthy transform was found.
        """
        t_start = time.perf_counter()
        if refine is not None and refine not in REFINEMENTS:
            raise ConfigError(
                f"refine: {refine!r}; expected one of {list(REFINEMENTS)} or None (pipeline.refine)"
            )
        timings = {"pyramid": 0.0, "features": 0.0}
        # 1. both clouds prepared (a PreparedCloud is used as it is)
        ref = self._prepared(target, "target", timings)
        _check_cancel(cancel)
        src = self._prepared(source, "source", timings)
        counts = {**_prefixed("target", ref.counts), **_prefixed("source", src.counts)}
        for name, cloud in (("target", ref), ("source", src)):
            if cloud.degenerate:
                return self._failed_input(
                    f"{name}: {cloud.degenerate}", timings, counts, t_start, ref.warnings + src.warnings
                )
        check_memory(self._matching_mib(ref, src), "matching these clouds", "source/target", self.cfg)
        stages: list[Stage] = []
        # 2. with a prior: the stage it restricts, kept when it passes the check
        prior_note = ""
        if prior is not None:
            _check_cancel(cancel)
            prior = _shift(-ref.origin) @ np.asarray(prior, dtype=np.float64) @ _shift(src.origin)
            stage = self._prior_stage(ref, src, prior)
            stages.append(stage)
            why = self._prior_check(stage, prior, ref, src)
            if not why:
                return self._finish(
                    ref,
                    src,
                    stages,
                    stage,
                    StopReason.PRIOR_ACCEPTED,
                    timings,
                    counts,
                    t_start,
                    "accepted",
                    refine,
                )
            prior_note = f"rejected: {why}"
        # 3. the global stage, and the SC Classifier's early exit
        _check_cancel(cancel)
        kept = self._global_stage(ref, src)
        stages.append(kept)
        if not kept.lgr.valid:
            stop = StopReason.NO_HYPOTHESIS
        elif self.classifier.exit_after_global(kept.score):
            stop = StopReason.GLOBAL_THRESHOLD
        else:  # 4. local stages on Refined Nodes
            kept, stop = self._local_stages(ref, src, kept, stages, cancel)
        # 5. acceptance, optional ICP, result
        return self._finish(ref, src, stages, kept, stop, timings, counts, t_start, prior_note, refine)

    # -- steps ---------------------------------------------------------------------------------
    def _matching_mib(self, ref: PreparedCloud, src: PreparedCloud) -> float:
        """Working memory (MiB) of coarse matching and the patch pairs of one stage."""
        if ref.nodes is None or src.nodes is None:
            return 0.0
        m, n = len(ref.nodes.points), len(src.nodes.points)
        k = self.cfg.matching.points_per_patch
        pairs = max(self.cfg.matching.num_correspondences, self.cfg.prior.num_correspondences)
        block = min(m * n, DENSE_ENTRIES)  # coarse matching works in blocks of this many pairs
        return (block * 4 * 8 + pairs * k * k * 4 * 12) / MIB

    def _prepared(self, cloud, name: str, timings: dict) -> PreparedCloud:
        if isinstance(cloud, PreparedCloud):
            if cloud.key != self.key:
                raise InputError(
                    f"{name}: prepared by a pipeline with other pyramid / matcher "
                    f"settings; prepare it with this pipeline"
                )
            return cloud
        prepared = self.prepare(cloud, name)
        for k in ("pyramid", "features"):
            timings[k] += prepared.timings.get(k, 0.0)
        timings["features"] += prepared.timings.get("nodes", 0.0)
        return prepared

    def _prior_stage(self, ref: PreparedCloud, src: PreparedCloud, prior) -> Stage:
        """The global nodes matched only where the prior puts them near each other."""
        t = time.perf_counter()
        T = torch.as_tensor(np.asarray(prior, dtype=np.float64), device=self.device)
        ref_nodes, src_nodes = ref.nodes.points.double(), src.nodes.points.double()
        radius = self.cfg.prior.node_radius

        def allowed(rows, cols):  # (R, N') block of node pairs the prior puts near each other
            return prior_pair_mask(ref_nodes[rows], src_nodes[cols], T, radius)

        # the node pairs agree with the prediction: the best hypothesis alone is refined (the
        # paper's LGR; refining 64 costs +10 % a real KITTI-raw frame, RPE 1.57 against 1.43 cm)
        one = dataclasses.replace(self.cfg.lgr, refined_hypotheses=1, first_refinement_radius=1.0)
        lgr = self.matching(
            0,
            ref.features,
            src.features,
            ref.nodes,
            src.nodes,
            self.cfg.prior.num_correspondences,
            allowed,
            one,
        )
        score = self.classifier.score(lgr)
        self._sync()
        return Stage(
            ref.nodes, src.nodes, lgr, stage_record(PRIOR_STAGE, lgr, score, ref.nodes, src.nodes, t)
        )

    def _prior_check(self, stage: Stage, prior, ref: PreparedCloud, src: PreparedCloud) -> str:
        """Why the prior stage's transform is not to be trusted, or ''."""
        p = self.cfg.prior
        if not stage.lgr.valid:
            return "no hypothesis"
        fine = self.cfg.pyramid.fine_level
        smaller = max(1, min(len(ref.pyramid.points[fine]), len(src.pyramid.points[fine])))
        if stage.score / smaller < p.min_sc_fraction:
            return (
                f"SC score {stage.score:.0f} ({stage.score / smaller:.3f} of the fine points) < "
                f"prior.min_sc_fraction {p.min_sc_fraction:g}"
            )
        T = stage.lgr.transform.double().cpu().numpy()
        prior = np.asarray(prior, dtype=np.float64)
        dt, dr = relative_translation_error(T, prior), relative_rotation_error(T, prior)
        if dt > p.max_translation or dr > p.max_rotation_deg:
            return (
                f"{dt:.2f} m / {dr:.2f} deg from the prediction (limits {p.max_translation:g} m / "
                f"{p.max_rotation_deg:g} deg)"
            )
        _, why, _ = self._accept(stage, ref, src)
        return why

    def _global_stage(self, ref: PreparedCloud, src: PreparedCloud) -> Stage:
        t = time.perf_counter()
        lgr = self.matching(0, ref.features, src.features, ref.nodes, src.nodes)
        score = self.classifier.score(lgr)
        self._sync()
        return Stage(ref.nodes, src.nodes, lgr, stage_record("global", lgr, score, ref.nodes, src.nodes, t))

    def _local_stages(
        self, ref: PreparedCloud, src: PreparedCloud, kept: Stage, stages: list, cancel
    ) -> tuple[Stage, StopReason]:
        """Local stages on the Refined Nodes of the stage kept so far, until the classifier stops."""
        rng = np.random.default_rng(self.cfg.pipeline.seed)
        for it in range(1, self.cfg.pipeline.max_local_iterations + 1):
            _check_cancel(cancel)
            if kept.lgr.num_inliers < 2:
                return kept, StopReason.TOO_FEW_CORRESPONDENCES
            t = time.perf_counter()
            nodes = self.refined_nodes(it, ref.features, src.features, *inlier_matches(kept.lgr), rng)
            if nodes is None:
                return kept, StopReason.TOO_FEW_REFINED_NODES
            ref_nodes, src_nodes, info = nodes
            lgr = self.matching(it, ref.features, src.features, ref_nodes, src_nodes)
            score = self.classifier.score(lgr)
            self._sync()
            stage = Stage(
                ref_nodes,
                src_nodes,
                lgr,
                stage_record(f"local_{it}", lgr, score, ref_nodes, src_nodes, t, info),
            )
            stages.append(stage)
            if not lgr.valid:
                return kept, StopReason.NO_HYPOTHESIS
            if self.classifier.stop_local(it, kept.score, score):
                return kept, StopReason.LOCAL_THRESHOLD
            kept = stage
        return kept, StopReason.MAX_ITERATIONS

    def refined_nodes(
        self,
        it: int,
        ref: CloudFeatures,
        src: CloudFeatures,
        matched: tuple,
        scores: tuple,
        rng: np.random.Generator,
    ) -> tuple[Nodes, Nodes, dict] | None:
        """The nodes of local stage `it`: Refined Nodes of each cloud seeded by its matched points.

        `matched` = (target points (L, 3), source points (L', 3)) and `scores` their weights
        ((L,), (L',)), float numpy arrays: the previous stage's inlier correspondences at
        inference, possibly GT-forced ones in training. Returns (target nodes, source nodes,
        record info), or None when a cloud has fewer than refined_nodes.min_nodes.
        """
        cfg, fine = self.cfg, self.cfg.pyramid.fine_level
        ref_rn, src_rn = [
            refine_nodes(
                points,
                weights,
                cloud.pyramid.points[fine],
                len(cloud.node_points),
                it,
                cfg.refined_nodes,
                rng,
            )  # target first: one rng, in order
            for cloud, points, weights in zip((ref, src), matched, scores)
        ]
        if min(len(ref_rn.indices), len(src_rn.indices)) < cfg.refined_nodes.min_nodes:
            return None
        nodes = []
        for cloud, rn in ((ref, ref_rn), (src, src_rn)):
            idx = torch.from_numpy(rn.indices).to(cloud.fine_points.device)
            nodes.append(self.make_nodes(cloud, cloud.fine_points[idx], idx))
        info = {
            "clusters": [ref_rn.num_clusters, src_rn.num_clusters],
            "eps": [ref_rn.eps, src_rn.eps],
            "min_pts": [ref_rn.min_pts, src_rn.min_pts],
            "radius": [ref_rn.radius, src_rn.radius],
        }
        return nodes[0], nodes[1], info

    def _finish(
        self,
        ref: PreparedCloud,
        src: PreparedCloud,
        stages: list,
        kept: Stage,
        stop: StopReason,
        timings: dict,
        counts: dict,
        t_start: float,
        prior_note: str,
        refine: str | None = None,
    ) -> Result:
        """Acceptance of the kept stage, optional ICP, and the Result."""
        cfg = self.cfg
        refine = cfg.pipeline.refine if refine is None else refine
        for s in stages:
            timings[s.record.name] = s.record.time_s
        kept.record.accepted = True
        best = kept.lgr
        T = best.transform.double().cpu().numpy()  # between the centred clouds
        corr = {
            "target": best.ref_corr_points.cpu().numpy().astype(np.float64) + ref.origin,
            "source": best.src_corr_points.cpu().numpy().astype(np.float64) + src.origin,
            "scores": best.corr_scores.cpu().numpy(),
            "inliers": best.inlier_masks.cpu().numpy(),
        }
        success, reason, acceptance = self._accept(kept, ref, src)
        refined = False
        if success and refine == "icp":
            t = time.perf_counter()
            T = point_to_plane_icp(
                src.icp_points(cfg.icp), ref.icp_target(cfg.icp), T, cfg.icp, source_voxelised=True
            )
            timings["refine"] = time.perf_counter() - t
            refined = True
        timings["total"] = time.perf_counter() - t_start
        T = _shift(ref.origin) @ T @ _shift(-src.origin) if success else np.eye(4)
        return Result(
            transform=T,
            success=success,
            exit_stage=kept.record.name if success else "failed",
            stop_reason=stop.value,
            stages=[s.record for s in stages],
            timings=timings,
            num_points=counts,
            correspondences=corr,
            failure_reason=reason,
            refined=refined,
            prior=prior_note,
            warnings=ref.warnings + src.warnings,
            acceptance=acceptance,
        )

    def _failed_input(
        self, reason: str, timings: dict, counts: dict, t_start: float, warnings: list
    ) -> Result:
        timings["total"] = time.perf_counter() - t_start
        return Result(
            transform=np.eye(4),
            success=False,
            exit_stage="failed",
            stop_reason=StopReason.DEGENERATE_INPUT.value,
            stages=[],
            timings=timings,
            num_points=counts,
            correspondences=_empty_correspondences(),
            failure_reason=reason,
            warnings=warnings,
        )

    def _accept(
        self, stage: Stage, ref: PreparedCloud, src: PreparedCloud
    ) -> tuple[bool, str, Acceptance | None]:
        """(success, failure reason, measures) of a stage's transform (centred clouds); kept on
        the stage, which is judged once."""
        if stage.verdict is None:
            stage.verdict = self._verdict(stage, stage.lgr.transform.double().cpu().numpy(), ref, src)
        return stage.verdict

    def _verdict(
        self, stage: Stage, T: np.ndarray, ref: PreparedCloud, src: PreparedCloud
    ) -> tuple[bool, str, Acceptance | None]:
        ok, why = self._judge(stage.lgr, T)
        if not stage.lgr.valid:
            return ok, why, None
        fine = self.cfg.pyramid.fine_level
        sc = stage.score if self.cfg.classifier.metric == "sc" else sc_metric(stage.lgr, self.cfg.classifier)
        acc = measure(
            stage.lgr,
            sc,
            T,
            ref.pyramid.points[fine],
            ref.pyramid.tree(fine),
            ref.fine_normals(self.cfg),
            src.pyramid.points[fine],
            self.cfg.acceptance,
            self.cfg.classifier.max_correspondences,
        )
        if ok:
            why = check(acc, self.cfg.acceptance)
        return not why, why, acc

    def _judge(self, best: LGRResult, T: np.ndarray) -> tuple[bool, str]:
        """Is the kept stage's transform trustworthy? (enough inliers, spread in 3D, rigid)."""
        if not best.valid:
            return False, "no patch pair produced a transform hypothesis (no matches)"
        n_in = best.num_inliers
        if n_in < self.cfg.pipeline.min_inliers:
            return False, (
                f"{n_in} inlier correspondences, fewer than pipeline.min_inliers = "
                f"{self.cfg.pipeline.min_inliers}"
            )
        src_in = best.src_corr_points[best.inlier_masks].double()
        centred = src_in - src_in.mean(0)
        ev = torch.linalg.eigvalsh(centred.T @ centred / len(src_in))
        if float(ev[1]) < (0.1 * self.cfg.lgr.acceptance_radius) ** 2:
            return False, "inlier correspondences are (nearly) collinear: the rotation is unconstrained"
        if not is_rigid(T, tol=1e-4):
            return False, "the estimated transform is not a proper rigid transform"
        return True, ""


def inlier_matches(lgr: LGRResult) -> tuple[tuple, tuple]:
    """((target points, source points), (scores, scores)) of a stage's inlier correspondences, as
    float64 points and float32 scores (numpy): the seeds of the next stage's Refined Nodes."""
    inl = lgr.inlier_masks
    scores = lgr.corr_scores[inl].cpu().numpy()
    points = tuple(
        p[inl].cpu().numpy().astype(np.float64) for p in (lgr.ref_corr_points, lgr.src_corr_points)
    )
    return points, (scores, scores)


def _empty_correspondences() -> dict:
    z = np.zeros((0, 3), dtype=np.float32)
    return {"target": z, "source": z.copy(), "scores": np.zeros(0, np.float32), "inliers": np.zeros(0, bool)}


def register(
    source, target, config: DiprConfig | str | dict = "kitti", overrides: dict | None = None
) -> Result:
    """One-shot `DiprPipeline(config, overrides).register(source, target)`."""
    return DiprPipeline(config, overrides).register(source, target)


__all__ = [
    "DiprPipeline",
    "PreparedCloud",
    "Result",
    "StageRecord",
    "StopReason",
    "register",
    "resolve_device",
]
