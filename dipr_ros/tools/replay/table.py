"""The human-readable report of a dipr_replay summary: per-pair rows and the totals."""

from __future__ import annotations


def format_table(summary: dict, max_rows: int = 40) -> str:
    """Human-readable per-pair rows (up to max_rows) and the summary."""
    fmt = lambda v, f: "-" if v is None else format(v, f)
    lines = []
    rows = summary["pairs"]
    if rows:
        lines.append(
            f"{'pair':>5s} {'target':>6s} {'stamp s':>14s} {'ok':>3s} {'exit':>9s} "
            f"{'inliers':>7s} {'time s':>7s} {'RRE deg':>8s} {'RTE m':>7s} {'reg RTE':>7s}"
        )
        half = max_rows // 2
        shown = rows if len(rows) <= max_rows else rows[:half] + [None] + rows[-half:]
        for r in shown:
            if r is None:
                lines.append(f"{'...':>5s} ({len(rows) - 2 * half} more rows in pairs.jsonl)")
                continue
            lines.append(
                f"{r['index']:5d} {r['target_index']:6d} {r['stamp']:14.3f} "
                f"{'yes' if r['success'] else 'NO':>3s} {_exit(r):>9s} "
                f"{r['inliers']:7d} {r['time_s']:7.3f} {fmt(r.get('rre_deg'), '8.3f')} "
                f"{fmt(r.get('rte_m'), '7.3f')} {fmt(r.get('registration_rte_m'), '7.3f')}"
            )
        lines.append("")
    c, rate = summary["counts"], summary["rate"]
    lines.append(
        f"status {summary['status']}: {c['clouds']} clouds, {c['pairs']} pairs "
        f"({c['registered']} registered, {c['failed']} failed), {c['cloud_errors']} "
        f"unusable clouds, {fmt(rate['pairs_per_s'], '.2f')} pairs/s over "
        f"{rate['wall_s']:.1f} s (bag {rate['bag_duration_s']:.1f} s)"
    )
    lines.append(f"exit stages: {summary['exit_stages']}")
    t = summary.get("tracking")
    if t:
        recovered = ", ".join(f"{k} {v}" for k, v in t["recovered"].items())
        gaps = ", ".join(f"{g['last_tracked_index']}..{g['reanchor_index']}" for g in t["gaps"])
        lines.append(
            f"tracking: steps recovered by retry ({recovered}), {t['steps_failed']} steps without a "
            f"pose, {t['tracking_lost']} tracking lost (re-anchored){': gaps ' + gaps if gaps else ''}"
        )
    line = stage_time_line(summary["stage_time_s"], summary["counts"]["pairs"])
    if line:
        lines.append(line)
    m = summary.get("metrics")
    if m:
        lines.append(
            f"ground truth {m['gt_topic']}: {m['pairs_with_gt']} pairs, RR "
            f"{fmt(None if m['rr'] is None else 100 * m['rr'], '.1f')} %, median RRE "
            f"{fmt(m['rre_deg'].get('median'), '.3f')} deg, median RTE "
            f"{fmt(m['rte_m'].get('median'), '.3f')} m of the published poses; the registration "
            f"before the local-map refinement (reg): median RRE "
            f"{fmt(m['registration_rre_deg'].get('median'), '.3f')} deg, RTE "
            f"{fmt(m['registration_rte_m'].get('median'), '.3f')} m"
        )
        if m.get("ate_m"):
            a, r = m["ate_m"], m["rpe"]
            lines.append(
                f"ATE ({a['align']}) RMSE {fmt(a['rmse'], '.3f')} m, max "
                f"{fmt(a['max'], '.3f')} m over {a['n']} poses; RPE (delta 1) "
                f"{fmt(r['translation_m']['rmse'], '.3f')} m / "
                f"{fmt(r['rotation_deg']['rmse'], '.3f')} deg RMSE"
            )
    for p in summary["problems"][:20]:
        lines.append(f"problem: {p}")
    if len(summary["problems"]) > 20:
        lines.append(f"... {len(summary['problems']) - 20} more problems in summary.json")
    return "\n".join(lines)


def _exit(row: dict) -> str:
    """The exit stage, or for a step saved by a retry / a re-anchor (core.odometry) its name."""
    names = {
        "no_prior": "+noprior",
        "previous_scan": "+prevscan",
        "local_map": "+map",
        "reanchor": "REANCHOR",
    }
    return names.get(row.get("recovery", ""), row["exit_stage"])


# what the registration's timings hold besides the stages (DiprPipeline.register's `timings`)
PREPARATION = ("pyramid", "features")


def stage_time_line(stage_time_s: dict, registrations: int) -> str:
    """The median time of a registration, then of each stage over the registrations that ran it
    (the stages run on different frames: their medians do not add up to the total), and whether
    the clouds were prepared before the registration (prefetch), outside these times."""
    total = stage_time_s.get("total") or {}
    if not total.get("n"):
        return ""
    parts = [f"time per registration s (median of {total['n']}): {total['median']:.3f}"]
    stages = [
        f"{k} {v['median']:.3f} ({v['n']} of {registrations})"
        for k, v in stage_time_s.items()
        if v.get("n") and k != "total" and k not in PREPARATION
    ]
    if stages:
        parts.append("by stage, median over the registrations that ran it: " + ", ".join(stages))
    prepared = [k for k in PREPARATION if (stage_time_s.get(k) or {}).get("n")]
    if prepared and all(stage_time_s[k]["max"] == 0.0 for k in prepared):
        parts.append("clouds prepared before the registration (pyramid, features: not in these times)")
    else:
        parts += [f"{k} {stage_time_s[k]['median']:.3f}" for k in prepared]
    return "; ".join(parts)
