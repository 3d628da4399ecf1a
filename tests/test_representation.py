"""Skeletons, expmap forward kinematics and the bone-to-bone Lie representation."""

from __future__ import annotations

import numpy as np
import pytest

from stlie import lie
from stlie.errors import PoseError
from stlie.representation import chain_slices, lie_to_positions, positions_to_lie, torso_frame
from stlie.skeleton import ARM, CMU, H36M, SKELETONS, arm_keypoints_from_body, arm_keypoints_with_root, expmap_columns, forward_kinematics


@pytest.mark.parametrize("skel", [H36M, CMU, ARM], ids=lambda s: s.name)
def test_zero_pose_gives_rest_skeleton(skel):
    pos, rot = forward_kinematics(skel, np.zeros(expmap_columns(skel)))
    assert np.allclose(pos, skel.rest_positions())
    assert np.allclose(rot, np.eye(3))


def test_skeleton_tables_have_the_documented_sizes():
    assert H36M.num_joints == 32 and CMU.num_joints == 38
    assert len(H36M.chains) == 5 and len(CMU.chains) == 5
    # Martinez bone lengths of the reference table (mm): upper arm, forearm, thigh, shin.
    assert np.allclose(H36M.bone_lengths[[18, 19, 2, 3]] * 1000, [278.88, 251.73, 442.89, 454.21], atol=0.01)
    for skel in SKELETONS.values():
        assert all(p < j for j, p in enumerate(skel.parents))


def test_single_joint_rotation_moves_only_its_subtree():
    frame = np.zeros(expmap_columns(H36M))
    frame[3 + 3 * 18 : 6 + 3 * 18] = [0.0, 0.0, np.pi / 2]  # left forearm (elbow) joint
    pos, _ = forward_kinematics(H36M, frame)
    rest = H36M.rest_positions()
    moved = np.linalg.norm(pos - rest, axis=1) > 1e-9
    assert set(np.flatnonzero(moved)) == {19, 20, 21, 22, 23}
    # The forearm keeps its length and turns by 90 degrees about the elbow.
    f_rest, f_new = rest[19] - rest[18], pos[19] - pos[18]
    assert np.isclose(np.linalg.norm(f_new), np.linalg.norm(f_rest))
    assert np.isclose(f_rest @ f_new, 0.0, atol=1e-12)


def test_rest_arm_pose_has_hand_computed_vectors():
    pts = ARM.rest_positions()
    w, lengths, _ = positions_to_lie(ARM, pts)
    order = list(ARM.bone_joints)  # torso: L clavicle, R clavicle; then each arm
    # Clavicles point left/right from the torso frame's forward axis: +-90 deg about z.
    assert np.allclose(w[order.index(1)], [0, 0, np.pi / 2])
    assert np.allclose(w[order.index(4)], [0, 0, -np.pi / 2])
    # Hanging upper arm: 90 deg down from the clavicle, about the clavicle frame's y axis.
    assert np.allclose(w[order.index(2)], [0, np.pi / 2, 0])
    assert np.allclose(w[order.index(3)], 0.0)  # straight elbow
    assert np.allclose(lengths, ARM.segment_lengths)


def test_elbow_bend_gives_the_expected_vector():
    pts = ARM.rest_positions()
    # Bend the left elbow 90 degrees: the forearm points forward (+x).
    pts[3] = pts[2] + np.array([0.26, 0.0, 0.0])
    w, _, _ = positions_to_lie(ARM, pts)
    order = list(ARM.bone_joints)
    # By hand: the upper-arm frame is Rz(90) Ry(90); its axes in torso coordinates are
    # x = (0, 0, -1), y = (-1, 0, 0), z = (0, 1, 0). Forward (1, 0, 0) in that frame is
    # (0, -1, 0), reached from x by -90 degrees about z.
    assert np.allclose(w[order.index(3)], [0, 0, -np.pi / 2])
    assert np.isclose(np.linalg.norm(w[order.index(3)]), np.pi / 2)


def test_representation_ignores_global_position_and_heading():
    rng = np.random.default_rng(3)
    pts = ARM.rest_positions() + rng.normal(scale=0.05, size=(7, 3))
    pts[0] = 0.5 * (pts[1] + pts[4])
    w0, _, _ = positions_to_lie(ARM, pts)
    yaw = lie.exp(np.array([0, 0, 1.234]))
    w1, _, _ = positions_to_lie(ARM, pts @ yaw.T + np.array([3.0, -2.0, 0.5]))
    assert np.allclose(w0, w1)
    # A lean (rotation about a horizontal axis) is kept.
    lean = lie.exp(np.array([0, 0.4, 0]))
    w2, _, _ = positions_to_lie(ARM, pts @ lean.T)
    assert not np.allclose(w0, w2)


def test_torso_frame_is_a_rotation():
    frame = torso_frame(ARM, ARM.rest_positions())
    assert np.allclose(frame.rotation @ frame.rotation.T, np.eye(3))
    assert np.isclose(np.linalg.det(frame.rotation), 1.0)


def test_bad_poses_raise_clear_errors():
    pts = ARM.rest_positions()
    bad = pts.copy()
    bad[2, 0] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        positions_to_lie(ARM, bad)
    with pytest.raises(PoseError, match="shape"):
        positions_to_lie(ARM, pts[:5])
    same = pts.copy()
    same[4] = same[1] + np.array([0, 0, 0.3])  # shoulders stacked vertically
    with pytest.raises(PoseError, match="torso frame"):
        positions_to_lie(ARM, same)
    with pytest.raises(PoseError, match="columns"):
        forward_kinematics(H36M, np.zeros(98))


def test_chain_slices_cover_every_bone():
    for skel in SKELETONS.values():
        sl = chain_slices(skel)
        assert sum(s.stop - s.start for s in sl.values()) == len(skel.bone_joints)


@pytest.mark.data
def test_round_trip_on_real_h36m_and_cmu_frames(data_root):
    from stlie.data.textfile import read_table

    h = read_table(data_root / "h36m_expmap/dataset/S1/greeting_1.txt.gz", 99, ",")[::25]
    c = read_table(data_root / "cmu_mocap_expmap/train/directing_traffic/directing_traffic_1.txt.gz", 117, ",")[::60]
    for skel, frames in ((H36M, h), (CMU, c)):
        pos, _ = forward_kinematics(skel, frames)
        w, lengths, frame = positions_to_lie(skel, pos)
        rebuilt = lie_to_positions(skel, w, lengths, frame)
        joints = list(skel.bone_joints)
        assert np.abs(rebuilt[:, joints] - pos[:, joints]).max() < 1e-6
        # CMU segments are rigid, so the fixed rest lengths rebuild it exactly too.
        if skel is CMU:
            assert np.abs(lie_to_positions(skel, w, None, frame)[:, joints] - pos[:, joints]).max() < 1e-6
        # Arm keypoints extracted from the body round-trip through the ARM skeleton.
        arm = arm_keypoints_with_root(arm_keypoints_from_body(skel, pos))
        w, lengths, frame = positions_to_lie(ARM, arm)
        assert np.abs(lie_to_positions(ARM, w, lengths, frame) - arm).max() < 1e-6


@pytest.mark.data
def test_round_trip_on_real_assembly_keypoints(data_root):
    from stlie.data.assembly import load_recording

    segments, _ = load_recording(data_root, task=1, human=1, trial=1)
    kp = segments[0].keypoints_z_up[:200]
    arm = arm_keypoints_with_root(kp)
    w, lengths, frame = positions_to_lie(ARM, arm)
    assert np.abs(lie_to_positions(ARM, w, lengths, frame) - arm).max() < 1e-6


def test_closed_form_bone_frame_is_exp_of_the_minimal_rotation():
    from stlie.representation import _turn_x_to

    rng = np.random.default_rng(3)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 0] > -0.9]
    want = lie.exp(lie.min_rotation(np.broadcast_to(np.array([1.0, 0.0, 0.0]), d.shape), d))
    got = _turn_x_to(d)
    assert np.abs(got - want).max() < 1e-12
    assert np.allclose(got[:, :, 0], d)  # it turns x onto d
    assert np.allclose(got @ np.swapaxes(got, -1, -2), np.eye(3), atol=1e-12)


def test_bones_near_minus_x_round_trip_through_the_general_path():
    """An upper arm turned back along its shoulder bone (d_x = -1 in the reference frame) takes lie.exp, not the closed form."""
    rng = np.random.default_rng(4)
    w = rng.normal(size=(40, len(ARM.bone_joints), 3)) * 0.5
    elbow = ARM.bone_joints.index(ARM.joint_names.index("left_elbow"))  # the upper arm's slot
    w[:20, elbow] = [0.0, 0.0, np.pi]  # the upper arm turned all the way back along the shoulder bone
    pos = lie_to_positions(ARM, w)
    w2, lengths, frame = positions_to_lie(ARM, pos)
    assert np.abs(lie_to_positions(ARM, w2, lengths, frame) - pos).max() < 1e-9
    w3, _, _ = positions_to_lie(ARM, pos[20:])  # no bone near -x: the closed form, the same vectors
    assert np.abs(w3 - w2[20:]).max() < 1e-9
