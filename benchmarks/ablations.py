"""DIPR's ablations in bench_compare: the variants (local iterations, classifier, Refined Nodes,
learned checkpoints), the worker that runs them side by side, and their scores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from checkpoints import checkpoint_info
from harness import JobRunner
from methods import pipeline_run, set_threads, timed_call
from pair_sets import load_pairs_npz
from scoring import score_rows, summarize

ABLATION_GROUPS = ("iterations", "classifier", "refined_nodes", "learned")


# =============================================================================================
# the variants


def ablation_groups(spec: str) -> list[str]:
    """--ablations value -> the groups to run ('all', 'none' or a comma list)."""
    if spec == "all":
        return list(ABLATION_GROUPS)
    if spec == "none":
        return []
    groups = [g.strip() for g in spec.split(",") if g.strip()]
    bad = [g for g in groups if g not in ABLATION_GROUPS]
    if bad:
        raise SystemExit(f"--ablations: unknown group(s) {bad}; choose from {list(ABLATION_GROUPS)}")
    return groups


def ablation_variants(ablation_weights: dict[str, dict], groups=ABLATION_GROUPS) -> dict:
    """name -> {'group', 'label', 'overrides', 'voxel'}: the DIPR ablations of the paper (the
    'default' reference and the variants of `groups`)."""
    v: dict = {"default": {"group": "reference", "label": "preset defaults (= dipr_fpfh)", "overrides": {}}}
    v["iter0"] = {
        "group": "iterations",
        "label": "0 local iterations",
        "overrides": {"pipeline.max_local_iterations": 0},
    }
    for cls in (False, True):
        for k in range(1, 5):
            v[f"iter{k}_cls_{'on' if cls else 'off'}"] = {
                "group": "iterations",
                "label": f"{k} local iteration{'s' if k > 1 else ''}, classifier {'on' if cls else 'off'}",
                "overrides": {"pipeline.max_local_iterations": k, "classifier.enabled": cls},
            }
    v["classifier_off"] = {
        "group": "classifier",
        "label": "classifier off (preset iterations)",
        "overrides": {"classifier.enabled": False},
    }
    for m, label in (
        ("dbscan", "DBSCAN (paper)"),
        ("random", "random fine points"),
        ("average", "average centre"),
    ):
        v[f"nodes_{m}"] = {
            "group": "refined_nodes",
            "label": f"Refined Nodes: {label}, classifier off",
            "overrides": {"refined_nodes.method": m, "classifier.enabled": False},
        }
    for name, info in ablation_weights.items():
        v[f"learned_{name}"] = {
            "group": "learned",
            "label": f"learned '{name}' (shared encoder {info['shared_encoder']}, "
            f"Deeper Sampling {info['deeper_sampling']})",
            "overrides": info["overrides"],
            "voxel": info["voxel"],
            "checkpoint": info["path"],
        }
    return {k: x for k, x in v.items() if x["group"] == "reference" or x["group"] in groups}


def parse_ablation_weights(items: list[str], notes: list[str]) -> dict:
    """--ablation-weights name=PATH items -> {name: checkpoint info}; unreadable ones noted."""
    out = {}
    for item in items:
        if "=" not in item:
            notes.append(f"--ablation-weights {item!r} ignored: expected name=PATH")
            continue
        name, path = item.split("=", 1)
        info = checkpoint_info(Path(path))
        if "error" in info:
            notes.append(f"ablation '{name}' skipped: {info['error']}")
        else:
            out[name.strip()] = info
    if not out:
        notes.append(
            "learned ablations (shared vs separate encoders, Deeper Sampling on / off) "
            "skipped: they need checkpoints, e.g. --ablation-weights shared=a.pt "
            "separate=b.pt no_deeper_sampling=c.pt"
        )
    return out


# =============================================================================================
# parent side


def run_ablations(
    runner: JobRunner, variants: dict, datasets: list[dict], sets: dict, notes: list[str]
) -> dict:
    """{dataset: {variant: summary}} plus the time ratio to the 'default' variant."""
    job = {
        "task": "ablation",
        "method": "dipr_ablation",
        "variants": variants,
        "datasets": [{k: d[k] for k in ("name", "npz", "preset", "voxel")} for d in datasets],
    }
    res = runner(job, f"ablations ({len(variants)} variants, {sum(d['n'] for d in datasets)} pairs)")
    if "error" in res:
        notes.append(f"ablations failed: {res['error']}")
        return {}
    out = {}
    for ds, r in res["datasets"].items():
        for name, err in r["errors"].items():
            notes.append(f"ablation {name} on {ds} failed to set up: {err}")
        table = {name: summarize(score_rows(sets[ds], rows)) for name, rows in r["rows"].items()}
        for name, v in variants.items():
            if name not in table and name not in r["errors"]:
                notes.append(
                    f"ablation {name} not run on {ds}: its checkpoint is for voxel {v.get('voxel')} m"
                )
        base = table.get("default", {}).get("time_median_s")
        for s in table.values():
            t = s.get("time_median_s")
            s["time_ratio_vs_default"] = (t / base) if t and base else None
        out[ds] = {"variants": table, "same_config_as": r["aliases"]}
    return out


# =============================================================================================
# worker side


def worker_ablation(job: dict) -> dict:
    """Every DIPR variant on every dataset, interleaved per pair (ratios under the same load).

    Variants whose resolved configs are identical run once and are reported under each name."""
    from dipr_ros.core.pipeline import DiprPipeline

    set_threads(job)
    out: dict = {}
    for ds in job["datasets"]:
        groups: dict = {}  # resolved config -> (pipeline, [variant names])
        errors = {}
        for name, v in job["variants"].items():
            if v.get("voxel") is not None and not np.isclose(v["voxel"], ds["voxel"]):
                continue
            try:
                pipe = DiprPipeline(ds["preset"], v.get("overrides") or None)
            except Exception as exc:  # a bad checkpoint / override is reported
                errors[name] = f"{type(exc).__name__}: {exc}"
                continue
            key = json.dumps(pipe.cfg.to_dict(), sort_keys=True, default=str)
            groups.setdefault(key, (pipe, []))[1].append(name)
        pairs = load_pairs_npz(ds["npz"])
        rows: dict = {n: [] for _, names in groups.values() for n in names}
        if pairs and groups:
            timed_call(pipeline_run(next(iter(groups.values()))[0]), pairs[0][1], pairs[0][2])
        for pid, s, t in pairs:
            for pipe, names in groups.values():
                row = dict(id=pid, **timed_call(pipeline_run(pipe), s, t))
                for n in names:
                    rows[n].append(row)
        out[ds["name"]] = {
            "rows": rows,
            "errors": errors,
            "aliases": [names for _, names in groups.values() if len(names) > 1],
        }
    return {"datasets": out}
