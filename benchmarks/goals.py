"""The goals of issues 10 and 14, checked on a bench_realtime report: per DIPR variant and
sequence (steps registered, RPE beside KISS-ICP, frame time, CPU hog), the gate check, the node."""

from __future__ import annotations

from realtime_variants import GOALS, NODE_VARIANTS


def goal(name: str, subject: str, value, target: str, met: bool) -> list[dict]:
    """One goal check ([] when there is no value to check)."""
    return (
        []
        if value is None
        else [{"goal": name, "subject": subject, "value": value, "target": target, "met": bool(met)}]
    )


def odometry_goals(subject: str, runs: dict, kiss: dict | None, timed: bool) -> list[dict]:
    """The goals of one DIPR variant on one sequence (quiet run; time goals on timed sequences)."""
    t, a, x = runs["quiet"]["timing"], runs["quiet"]["accuracy"], runs["ratios"]
    out = goal(
        "steps ok %", subject, 100 * a["steps_ok"] / max(a["steps"], 1), "100", a["steps_ok"] == a["steps"]
    )
    if kiss:
        out += goal(
            "RPE t median m",
            subject,
            a["rpe_t_median_m"],
            f"<= KISS-ICP's {kiss['rpe_t_median_m']:.3f}",
            a["rpe_t_median_m"] <= kiss["rpe_t_median_m"],
        )
    if not timed:
        return out
    med, over, hog = t["frame_median_s"], x["over_kiss_icp_quiet"], x["hog_over_quiet_median"]
    return (
        out
        + goal(
            "frame median s",
            subject,
            med,
            f"<= {GOALS['frame_median_s']}",
            med is not None and med <= GOALS["frame_median_s"],
        )
        + goal(
            "x KISS-ICP (median)",
            subject,
            over,
            f"<= {GOALS['x_kiss_icp']}",
            over is not None and over <= GOALS["x_kiss_icp"],
        )
        + goal(
            "CPU hog / quiet (median)",
            subject,
            hog,
            f"<= {GOALS['hog_over_quiet']}",
            hog is not None and hog <= GOALS["hog_over_quiet"],
        )
    )


def goal_checks(report: dict) -> list[dict]:
    """The goals of issues 10 / 14: every DIPR variant and sequence, the gate check, the node."""
    out, timed = [], {s["name"] for s in report["sequences"] if s["hog"]}
    for seq, methods in report["odometry"].items():
        kiss = methods.get("kiss_icp", {}).get("quiet", {}).get("accuracy")
        for name, runs in methods.items():
            if report["methods"][name]["role"] == "dipr" and "accuracy" in runs.get("quiet", {}):
                out += odometry_goals(f"{seq}: {report['methods'][name]['label']}", runs, kiss, seq in timed)
    for seq, variants in report["gate_check"].items():
        for name, g in variants.items():
            out += goal(
                "gate violations",
                f"{seq}: {report['methods'][name]['label']}",
                g.get("violations"),
                "0",
                g.get("violations") == 0,
            )
    for name, runs in report["node"].items():
        drops = runs.get("quiet", {}).get("queue_drops")
        out += goal("node queue drops (quiet)", NODE_VARIANTS[name]["label"], drops, "0", drops == 0)
    return out
