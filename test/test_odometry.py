"""ScanOdometry on a simulated drive: accumulated poses, keyframe policies, failures, reset."""

import dataclasses

import numpy as np
import pytest

from dipr_ros.core.errors import ConfigError, InputError
from dipr_ros.core.geometry import inverse_transform, relative_rotation_error
from dipr_ros.core.odometry import REANCHOR, ScanOdometry
from dipr_ros.core.pipeline import DiprPipeline
from dipr_ros.sim import lidar_drive


@pytest.fixture(scope="module")
def drive():
    return lidar_drive(seed=3, num_scans=5, speed_mps=10.0, rate_hz=4.0)  # 2.5 m steps


@pytest.fixture(scope="module")
def pipe():
    return DiprPipeline("kitti")


def _gt(drive, k):
    return inverse_transform(drive["poses"][0]) @ drive["poses"][k]


@pytest.mark.slow
@pytest.mark.parametrize("policy, expected_keyframes", [("always", 5), ("distance", 5), ("angle", 1)])
def test_trajectory_and_keyframes(drive, pipe, policy, expected_keyframes):
    odo = ScanOdometry(pipe, keyframe_policy=policy, keyframe_distance=2.0, keyframe_angle_deg=30.0)
    ups = [odo.step(s) for s in drive["scans"]]
    assert ups[0].keyframe and ups[0].result is None and np.array_equal(ups[0].pose, np.eye(4))
    assert all(u.registered for u in ups)
    assert sum(u.keyframe for u in ups) == expected_keyframes
    err = [np.linalg.norm(u.pose[:3, 3] - _gt(drive, k)[:3, 3]) for k, u in enumerate(ups)]
    assert max(err) < 0.5, err
    assert relative_rotation_error(ups[-1].pose, _gt(drive, 4)) < 1.0
    # with the 'angle' policy every scan is registered against scan 0 (straight drive); its pose is
    # the identity, and products with it are exact
    if policy == "angle":
        np.testing.assert_array_equal(ups[2].relative, ups[2].pose)


def test_the_local_map_refines_a_step_instead_of_the_pair_icp(drive, pipe):
    """pipeline.refine (icp by default) is for pair results: a step is refined by the local map,
    or, with the map off, by the pair ICP."""
    assert pipe.cfg.pipeline.refine == "icp"
    odo = ScanOdometry(pipe)
    up = [odo.step(s) for s in drive["scans"][:2]][-1]
    assert up.registered and not up.result.refined and up.refinement is not None
    odo = ScanOdometry(pipe)
    odo.configure(local_map=dict(dataclasses.asdict(pipe.cfg.odometry.local_map), enabled=False))
    ups = [odo.step(s) for s in drive["scans"][:2]]
    assert ups[1].registered and ups[1].result.refined and ups[1].refinement is None


@pytest.mark.slow
def test_bad_scan_keeps_state_and_reset(drive, pipe):
    odo = ScanOdometry(pipe, keyframe_policy="always")
    with pytest.raises(InputError):
        odo.step(np.zeros((0, 3)))
    assert odo.count == 0  # a bad first scan is not a keyframe
    odo.step(drive["scans"][0])
    odo.step(drive["scans"][1])
    pose = odo.pose.copy()
    with pytest.raises(InputError):
        odo.step(np.full((100, 3), np.nan))
    np.testing.assert_array_equal(odo.pose, pose)
    plane = np.c_[np.random.default_rng(0).uniform(-30, 30, (20000, 2)), np.zeros(20000)]
    expected = odo.motion.predict(2.0)  # the step counter is the stamp
    up = odo.step(plane)  # degenerate: registered=False, pose predicted, keyframe kept, no retry
    assert not up.registered and not up.keyframe and np.array_equal(up.pose, expected)
    assert up.retries[0][0] == "all" and "degenerate" in up.retries[0][1] and up.failures == 1
    odo.reset()
    assert odo.count == 0 and np.array_equal(odo.step(drive["scans"][2]).pose, np.eye(4))


def test_invalid_policy(pipe):
    with pytest.raises(ConfigError, match="keyframe_policy"):
        ScanOdometry(pipe, keyframe_policy="sometimes")


# -- the motion prior and prepared scans ---------------------------------------------------------


@pytest.fixture(scope="module")
def drive10():  # a 12-scan simulation: the tests using it are marked slow
    return lidar_drive(seed=5, num_scans=12, speed_mps=10.0, rate_hz=10.0)  # 1 m steps


def _run(pipe, scans, stamps, **kw):
    odo = ScanOdometry(pipe, **kw)  # a keyframe every metre
    return odo, [odo.step(s, stamp=t) for s, t in zip(scans, stamps)]


@pytest.mark.slow
def test_constant_velocity_prior_is_used_and_accurate(drive10, pipe):
    scans, stamps = drive10["scans"][:8], [0.1 * k for k in range(8)]
    _, ups = _run(pipe, scans, stamps)
    assert ups[1].predicted is None and ups[1].result.prior == ""  # no velocity yet
    exits = [u.result.exit_stage for u in ups[2:]]
    assert exits.count("prior") >= 5, exits
    for k, u in enumerate(ups):
        assert u.registered
        assert np.linalg.norm(u.pose[:3, 3] - _gt(drive10, k)[:3, 3]) < 0.5
    _, off = _run(pipe, scans, stamps, motion_prior=False)
    assert all(u.result is None or u.result.prior == "" for u in off)


@pytest.mark.slow
def test_a_jump_is_not_accepted_through_the_prior(drive10, pipe):
    """Scan 10 arrives where scan 5 was expected: the prediction is 5 m off, the full pipeline runs."""
    order = [0, 1, 2, 3, 4, 10]
    _, ups = _run(pipe, [drive10["scans"][k] for k in order], [0.1 * k for k in range(len(order))])
    last = ups[-1]
    assert last.result.prior.startswith("rejected: ") and last.result.exit_stage != "prior"
    assert np.linalg.norm(last.pose[:3, 3] - _gt(drive10, 10)[:3, 3]) < 0.5


@pytest.mark.slow
def test_dropped_scans_are_bridged_by_the_stamps(drive10, pipe):
    order = [0, 1, 2, 6, 7]  # three scans lost: the prediction extrapolates over 0.4 s
    _, ups = _run(pipe, [drive10["scans"][k] for k in order], [0.1 * k for k in order])
    # the prediction, relative to the keyframe (scan 2), extrapolates the last step over 0.4 s
    kf_pose = ups[2].pose
    expected = inverse_transform(kf_pose) @ _gt(drive10, 6)
    assert np.linalg.norm(ups[3].predicted[:3, 3] - expected[:3, 3]) < 1.0
    assert all(u.registered for u in ups)
    assert np.linalg.norm(ups[-1].pose[:3, 3] - _gt(drive10, 7)[:3, 3]) < 0.5


@pytest.mark.slow
def test_prepared_scans_give_identical_odometry(drive10, pipe):
    scans, stamps = drive10["scans"][:5], [0.1 * k for k in range(5)]
    _, raw = _run(pipe, scans, stamps)
    odo = ScanOdometry(pipe)
    prepared = [odo.step(odo.prepare(s), stamp=t) for s, t in zip(scans, stamps)]
    for a, b in zip(raw, prepared):
        np.testing.assert_array_equal(a.pose, b.pose)
    # a scan prepared by a pipeline with other settings is prepared again, not rejected
    other = DiprPipeline("kitti", {"pyramid.voxel_size": 0.4})
    odo2 = ScanOdometry(pipe)
    ups = [odo2.step(other.prepare(s), stamp=t) for s, t in zip(scans, stamps)]
    for a, b in zip(raw, ups):
        np.testing.assert_array_equal(a.pose, b.pose)


@pytest.mark.slow
def test_configure_validates_and_keeps_the_trajectory(drive10, pipe):
    odo, _ = _run(pipe, drive10["scans"][:2], [0.0, 0.1])
    pose = odo.pose.copy()
    odo.configure(keyframe_distance=5.0)
    assert odo.config.keyframe_distance == 5.0 and odo.config.keyframe_policy == "distance"
    np.testing.assert_array_equal(odo.pose, pose)
    with pytest.raises(ConfigError, match="odometry.keyframe_distance"):
        odo.configure(keyframe_distance=-1.0)
    with pytest.raises(ConfigError, match="unknown odometry setting"):
        odo.configure(speed=3)


@pytest.mark.slow
def test_a_step_beyond_the_motion_limits_is_rejected(drive10, pipe):
    """10 m/s for 0.1 s steps; with max_speed 5 m/s every step is retried, then reported failed."""
    scans, stamps = drive10["scans"][:3], [0.0, 0.1, 0.2]
    odo, ups = _run(pipe, scans, stamps, max_speed=5.0)
    for u in ups[1:]:
        assert not u.registered and "faster than odometry.max_speed 5 m/s" in u.rejected
        assert u.result.success  # the registration itself was fine
        np.testing.assert_array_equal(u.pose, np.eye(4))  # the trajectory holds at the keyframe
    assert odo.count == 3
    _, ok = _run(pipe, scans, stamps)  # within the default limits
    assert all(u.registered and not u.rejected for u in ok)
    _, untimed = _run(pipe, scans, [None] * 3, max_speed=5.0)  # no stamps: no rates, no limits
    assert all(u.registered for u in untimed)


def _sweep_times(points, period=0.1):
    """(N,) seconds after the stamp of each point of a spinning sensor's sweep (by azimuth)."""
    return (np.arctan2(points[:, 1], points[:, 0]) + np.pi) / (2.0 * np.pi) * period


@pytest.mark.slow
def test_scans_prepared_ahead_are_deskewed_with_the_latest_motion(pipe):
    """Preparing scan k+1 while scan k is registered (the node's and replay's prefetch) deskews it
    with a velocity that step k then changes: step redoes it, so the poses equal the sequential run's."""
    drive = lidar_drive(seed=5, num_scans=5, speed_mps=5.0, rate_hz=10.0, azimuth_steps=900)
    scans, stamps = drive["scans"], drive["stamps"]
    times = [_sweep_times(s) for s in scans]
    sequential = ScanOdometry(pipe)
    poses = [sequential.step(s, stamp=t, times=dt).pose for s, t, dt in zip(scans, stamps, times)]
    ahead = ScanOdometry(pipe)
    nxt = ahead.prepare(scans[0], times[0])
    redone = 0
    for k in range(len(scans)):
        current = nxt
        if k + 1 < len(scans):  # prepared before step k updates the motion
            nxt = ahead.prepare(scans[k + 1], times[k + 1])
        before = ahead._deskew_velocity(times[k])
        redone += (
            current.raw["velocity"] is None
            and before is not None
            or (before is not None and not np.array_equal(before, current.raw["velocity"]))
        )
        np.testing.assert_array_equal(ahead.step(current, stamp=stamps[k]).pose, poses[k])
    assert redone >= 2  # the prefetched scans were deskewed with a stale velocity (or none)


# -- never lose track: the retries of a failed step and the re-anchor -----------------------------


def _error(u, drive, k) -> float:
    return float(np.linalg.norm(u.pose[:3, 3] - _gt(drive, k)[:3, 3]))


@pytest.fixture(scope="module")
def strict():
    """A pipeline that rejects every registration (its acceptance asks for an SC score above the
    number of fine points); its prepared clouds are the default pipeline's."""
    return DiprPipeline("kitti", {"acceptance.min_sc_fraction": 1.0})


@pytest.mark.slow
def test_successful_steps_do_not_retry(drive10, pipe):
    _, ups = _run(pipe, drive10["scans"][:6], [0.1 * k for k in range(6)])
    assert all(u.registered and u.recovery == "" and u.retries == () and u.failures == 0 for u in ups)


@pytest.mark.slow
def test_rejected_steps_are_recovered_on_the_local_map(drive10, pipe, strict):
    """Scans 4 and 5 are rejected by the acceptance; every scan is a keyframe (1 m steps), so the
    previous scan is the keyframe, and the constant-velocity prediction found on the local map
    saves them; the odometry then goes on as before."""
    runs = []
    for _ in range(2):  # the same input twice: the same bits
        odo = ScanOdometry(pipe)
        ups = []
        for k in range(9):
            odo.set_pipeline(strict if k in (4, 5) else pipe)
            ups.append(odo.step(drive10["scans"][k], stamp=0.1 * k))
        runs.append(ups)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.pose, b.pose)
    for k in (4, 5):
        u = ups[k]
        assert not u.result.success and u.recovery == "local_map" and u.registered, u.retries
        assert [name for name, _ in u.retries] == ["previous_scan", "local_map"]
        assert u.refinement.accepted and _error(u, drive10, k) < 0.1
    assert all(u.registered and u.recovery == "" for k, u in enumerate(ups) if k not in (4, 5))
    assert max(_error(u, drive10, k) for k, u in enumerate(ups)) < 0.2
    assert odo.tracking_lost == 0


@pytest.mark.slow
def test_a_rejected_step_is_recovered_against_the_previous_scan(drive, pipe):
    """The keyframe stays at scan 0 (policy angle, a straight drive); scan 3 is 7.5 m from it and
    2.5 m from scan 2. With an acceptance between the SC fractions of the two registrations, the
    keyframe's is rejected and the previous scan's is used."""
    scans = drive["scans"][:4]
    far = pipe.register(scans[3], scans[0]).acceptance.sc_fraction
    near = pipe.register(scans[3], scans[2]).acceptance.sc_fraction
    assert near > far  # what the test relies on
    between = DiprPipeline("kitti", {"acceptance.min_sc_fraction": (far + near) / 2.0})
    odo = ScanOdometry(pipe, keyframe_policy="angle", keyframe_angle_deg=30.0, motion_prior=False)
    ups = [odo.step(s, stamp=0.25 * k) for k, s in enumerate(scans[:3])]
    odo.set_pipeline(between)
    u = odo.step(scans[3], stamp=0.75)
    assert u.registered and u.recovery == "previous_scan" and u.retries == (("previous_scan", ""),)
    assert u.result.success and not u.keyframe and _error(u, drive, 3) < 0.2
    np.testing.assert_array_equal(u.reference, ups[2].pose)  # registered against scan 2
    assert np.linalg.norm(u.relative[:3, 3]) > 5.0  # still relative to the keyframe, scan 0


@pytest.mark.slow
def test_a_garbage_scan_is_predicted_and_tracking_goes_on(drive10, pipe):
    """A scan of noise between real ones: no retry saves it; its pose is the constant-velocity
    prediction (not registered) and the next scan is registered against the keyframe again."""
    noise = np.random.default_rng(1).uniform([-30, -30, -2], [30, 30, 5], (20000, 3))
    scans = drive10["scans"][:4] + [noise] + drive10["scans"][5:7]
    stamps = [0.1 * k for k in range(7)]
    odo = ScanOdometry(pipe)
    ups, predictions = [], []
    for s, t in zip(scans, stamps):
        predictions.append(odo.motion.predict(t))
        ups.append(odo.step(s, stamp=t))
    bad = ups[4]
    assert not bad.registered and not bad.keyframe and bad.failures == 1 and bad.recovery == ""
    np.testing.assert_array_equal(bad.pose, predictions[4])
    assert _error(bad, drive10, 4) < 0.5  # the prediction of a constant-speed drive
    assert [name for name, _ in bad.retries] == ["previous_scan", "local_map"] and bad.retries[1][1]
    assert all(u.registered and u.failures == 0 for u in ups[5:]) and odo.tracking_lost == 0
    assert max(_error(u, drive10, k) for k, u in zip([5, 6], ups[5:])) < 0.3


@pytest.mark.slow
def test_failures_in_a_row_reanchor_and_the_trajectory_goes_on(drive10, pipe, strict):
    """Scans 4-6 fail every retry (the acceptance rejects all registrations, and the pose found on
    the local map, 1 m in 0.1 s, is faster than a max_speed of 5 m/s):
    4 and 5 are predicted, 6 re-anchors (tracking lost once) at its prediction, and scan 7 is
    registered against it: the trajectory continues, without a jump to the identity."""
    odo = ScanOdometry(pipe)
    ups, predictions = [], {}
    for k in range(9):
        failing = k in (4, 5, 6)
        odo.set_pipeline(strict if failing else pipe)
        odo.configure(max_speed=5.0 if failing else pipe.cfg.odometry.max_speed)
        predictions[k] = odo.motion.predict(0.1 * k)
        ups.append(odo.step(drive10["scans"][k], stamp=0.1 * k))
    for k in (4, 5):
        u = ups[k]
        assert not u.registered and not u.keyframe and u.failures == k - 3 and u.recovery == ""
        assert "faster than odometry.max_speed" in dict(u.retries)["local_map"]
        np.testing.assert_array_equal(u.pose, predictions[k])
    anchor = ups[6]
    assert anchor.recovery == REANCHOR and anchor.keyframe and not anchor.registered
    assert anchor.failures == 3 and odo.tracking_lost == 1 and odo.failures == 0
    np.testing.assert_array_equal(anchor.pose, predictions[6])
    assert _error(anchor, drive10, 6) < 0.5
    for k in (7, 8):
        u = ups[k]
        assert u.registered and u.recovery == "" and _error(u, drive10, k) < 0.5
    assert np.linalg.norm(ups[7].pose[:3, 3]) > 5.0  # no jump back to the origin
    assert odo.count == 9 and ups[7].index == 7


def test_recovery_settings_are_validated(pipe):
    for key, bad in (("max_failures", 0), ("recovery_threshold", 0.0), ("recovery_min_overlap", 1.5)):
        with pytest.raises(ConfigError, match=f"odometry.{key}"):
            ScanOdometry(pipe, **{key: bad})
    odo = ScanOdometry(pipe, max_failures=5, recovery_threshold=3.0)
    assert (odo.config.max_failures, odo.config.recovery_threshold) == (5, 3.0)
