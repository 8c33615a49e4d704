"""benchmarks/bench_batch.py and bench_engines.py: the bag copies, the pose comparison, the table and
the RESULTS.md section from a made-up result (no run), the engine measurement with a fake engine."""

from __future__ import annotations

import json

import bench_batch
import bench_engines
from compare_report import FOREIGN_SECTIONS
from results_md import markdown_section


def test_bag_copies_link_to_their_source(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "metadata.yaml").write_text("m")
    (src / "src_0.db3").write_bytes(b"db")
    (src / "README.md").write_text("not part of the bag")
    (tmp_path / "bags").mkdir()
    bags = bench_batch.make_bags(src, 2, tmp_path / "bags")
    assert [b.name for b in bags] == ["src_0", "src_1"]
    for b in bags:
        assert sorted(f.name for f in b.iterdir()) == ["metadata.yaml", "src_0.db3"]
        assert (b / "src_0.db3").resolve() == (src / "src_0.db3").resolve()


def test_identical_poses(tmp_path):
    bags = [tmp_path / "bag0"]
    for run in ("a", "b"):
        (tmp_path / run / "bag0").mkdir(parents=True)
        for f in bench_batch.POSE_FILES:
            (tmp_path / run / "bag0" / f).write_text("1 0 0\n")
    assert bench_batch.identical(bags, tmp_path / "a", tmp_path / "b")
    (tmp_path / "b" / "bag0" / "poses_kitti.txt").write_text("1 0 0.0000001\n")
    assert not bench_batch.identical(bags, tmp_path / "a", tmp_path / "b")


def _round(seq: float, inline, batch: float) -> dict:
    b = {
        "wall_s": batch,
        "parallelism": 1.8,
        "replay_loop_s": [3.0],
        "task_wall_s": [3.5],
        "record_bytes": 900,
    }
    r = {"ceiling": 1.9, "sequential": {"wall_s": seq, "per_bag_s": [seq / 4] * 4}, "batch": b}
    r["identical_poses"] = True
    r["speedup_vs_sequential"] = seq / batch
    r["speedup_vs_inline"] = None if inline is None else inline / batch
    if inline is not None:
        r["inline"] = {"wall_s": inline}
    return r


def _result() -> dict:
    quiet = {"workload": "short", "condition": "quiet", "uptime_before": "load average: 1.00, 1.10, 1.20"}
    quiet["uptime_after"] = "load average: 1.50, 1.20, 1.20"
    quiet["rounds"] = [_round(40.0, 20.0, 20.0), _round(40.0, 20.0, 10.0), _round(40.0, 20.0, 40.0)]
    middle = quiet["rounds"][0]
    quiet.update({k: middle[k] for k in ("sequential", "inline", "batch", "speedup_vs_sequential")})
    quiet["split"] = {"wall_s": 15.0}
    quiet.update(speedup_vs_inline=1.0, ceiling=1.9, identical_poses=True, speedup_range=[1.0, 4.0])
    return {
        "date": "2026-12-21",
        "machine": {"cpu_count": 2},
        "bags": 4,
        "workers": 2,
        "task_bytes": 1500,
        "runs": [quiet],
        "workloads": {"short": {"source": "../shared/data/x", "mib": 40.0, "scans": 22, "paths": ["a"] * 4}},
    }


def test_table_and_section(monkeypatch, tmp_path):
    engines = {
        "note": "2 runs",
        "runs": [
            {"engine": e, "startup_s": s, "cluster_rss_mib": m, "processes": 3, "roundtrip_ms": 20.0}
            | {
                "throughput_ms": 5.0,
                "recovery_s": 0.2,
                "shutdown_s": 2.0,
                "uptime": "load average: 1.0, 1.0, 1.0",
            }
            for e, s, m in (("dask", 4.0, 150.0), ("ray", 16.0, 700.0))
        ],
    }
    results = tmp_path / "benchmarks" / "results"
    results.mkdir(parents=True)
    (results / "engines_2026-12-21.json").write_text(json.dumps(engines))
    monkeypatch.setattr(bench_batch, "ROOT", tmp_path)
    table = bench_batch.format_table(_result())
    assert table[0].startswith(
        "| bags | condition | ceiling | rounds | sequential dipr_replay s | inline s | 2 inline at once s |"
    )
    assert table[2] == (
        "| short: 4 x 22 scans | quiet | 1.90x | 3 | 40.0 | 20.0 | 15.0 | 20.0 | **2.00x** (1.00-4.00) "
        "| 1.00x | 1.80 | yes | 1.00, 1.10, 1.20 / 1.50, 1.20, 1.20 |"
    )
    section = bench_batch.section(_result())
    assert section.startswith(bench_batch.HEADING + "\n")
    assert "Ray cluster takes 4.0x as long to start and holds 4.7x the memory" in section
    assert "2.3 MiB of driver memory for 1000 bags" in section  # (1500 + 900) bytes a task
    assert markdown_section(section, bench_batch.HEADING).count("### ") == 3
    assert bench_batch.HEADING in FOREIGN_SECTIONS  # bench_compare keeps it when it rewrites RESULTS.md


class _FakeEngine:
    name = "fake"

    def start(self):
        self.killed = False

    def both_workers(self):
        return {1, 2}

    def roundtrip(self):
        return 1

    def many(self, n):
        return list(range(n))

    def kill_once(self, marker):
        return 7

    def stop(self):
        pass


def test_engine_measurement_with_a_fake_engine(tmp_path):
    out = bench_engines.measure(_FakeEngine(), tasks=5)
    assert out["engine"] == "fake" and out["workers_seen"] == 2 and out["recovered"]
    assert out["startup_s"] >= 0 and out["roundtrip_ms"] >= 0 and "load average" in out["uptime"]
