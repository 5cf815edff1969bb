import numpy as np
import pinocchio as pin
import pytest

from fastron_ompl.errors import InputError


@pytest.mark.parametrize("which", ["planar4", "panda"])
def test_batched_fk_matches_pinocchio(which, request, rng):
    scene, robot, _ = request.getfixturevalue(which)
    Q = robot.sample_uniform(20, rng)
    R, t = robot.primitive_poses(Q)
    for i, q in enumerate(Q):
        ref = robot.pin_primitive_poses(q)
        for g, T in enumerate(ref):
            np.testing.assert_allclose(R[i, g], T[:3, :3], atol=1e-12)
            np.testing.assert_allclose(t[i, g], T[:3, 3], atol=1e-12)


def test_point_jacobian_matches_finite_differences_and_batch(panda, rng):
    scene, robot, _ = panda
    joint, offset = 6, np.array([0.05, -0.02, 0.1])
    for q in robot.sample_uniform(5, rng) * 0.9:
        J = robot.point_jacobian(q, joint, offset)
        eps = 1e-6
        fd = np.zeros_like(J)
        for k in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[k] = eps
            fd[:, k] = (robot.points(q + dq, [joint], [offset])[0, 0]
                        - robot.points(q - dq, [joint], [offset])[0, 0]) / (2 * eps)
        np.testing.assert_allclose(J, fd, atol=1e-7)
        Jb = robot.point_jacobians(q[None], [joint], [offset])[0]
        np.testing.assert_allclose(Jb, J, atol=1e-12)
        # joints after the point's link do not move it
        assert np.allclose(J[:, joint:], 0.0)


def test_points_match_pinocchio_frames(panda, rng):
    scene, robot, _ = panda
    q = robot.sample_uniform(1, rng)[0]
    pin.forwardKinematics(robot.model, robot.data, q)
    p = robot.points(q, [3], [[0.1, 0.2, 0.3]])[0, 0]
    np.testing.assert_allclose(p, robot.data.oMi[3].act(np.array([0.1, 0.2, 0.3])), atol=1e-12)


def test_check_q_errors_name_the_field(planar2):
    _, robot, _ = planar2
    with pytest.raises(InputError, match=r"expected configurations with 2 joint values"):
        robot.check_q(np.zeros((3, 3)))
    with pytest.raises(InputError, match=r"Q\[1\]: non-finite"):
        robot.check_q([[0, 0], [np.nan, 0]])
    with pytest.raises(InputError, match=r"Q\[0\]\[1\] \(joint2\).*outside"):
        robot.check_q([[0, 4.0]])
